"""`groundstation link URI`: connect to a vehicle, report its state, optionally take off and
hover, then land. Ctrl-C or an error at any point: hover, then land, then exit."""

from __future__ import annotations

import asyncio
import json
import sys

from drivers.base import VehicleDriver
from drivers.errors import DriverError
from drivers.types import Telemetry
from groundstation.vehicles import open_vehicle


def _describe(t: Telemetry | None) -> dict[str, object]:
    if t is None:
        return {"flight_state": None}
    return {
        "flight_state": t.flight_state.value,
        "altitude_m": None if t.altitude_m is None else round(t.altitude_m, 3),
        "velocity_m_s": None
        if t.velocity_m_s is None
        else [round(float(v), 3) for v in t.velocity_m_s],
        "yaw_rad": None if t.yaw_rad is None else round(t.yaw_rad, 4),
        "battery_pct": t.battery_pct,
        "armed": t.armed,
        "mode": t.mode,
    }


class _Out:
    def __init__(self, as_json: bool) -> None:
        self.as_json = as_json

    def event(self, name: str, **fields: object) -> None:
        if self.as_json:
            print(json.dumps({"event": name, **fields}), flush=True)
        else:
            detail = ", ".join(f"{k} {v}" for k, v in fields.items() if v is not None)
            print(f"{name}: {detail}" if detail else name, flush=True)


async def run_link(uri: str, *, takeoff: bool, hover_s: float, as_json: bool) -> int:
    out = _Out(as_json)
    try:
        driver: VehicleDriver = open_vehicle(uri)
    except DriverError as exc:
        print(f"groundstation link: {exc}", file=sys.stderr)
        return 2
    code = 0
    try:
        async with driver:
            out.event("connected", uri=uri, **_describe(driver.telemetry))
            if takeoff:
                await driver.takeoff()
                out.event("airborne", **_describe(driver.telemetry))
                loop = asyncio.get_running_loop()
                end = loop.time() + hover_s
                next_report = loop.time() + 1.0
                driver.hover()
                while loop.time() < end:
                    t = await driver.next_telemetry(2.0)
                    if loop.time() >= next_report:
                        out.event("telemetry", **_describe(t))
                        next_report += 1.0
            # leaving the block hovers, then lands
    except DriverError as exc:
        out.event("error", message=str(exc))
        code = 1
    finally:
        out.event("closed", **_describe(driver.telemetry))
    return code
