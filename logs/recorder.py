"""One MCAP file per flight, written without ever blocking the control loop.

`record(topic, t_s, payload)` puts a message on a queue and returns at once (a full queue
drops it and counts it: the loop never waits for the disk); a writer thread encodes and
writes. Messages are JSON with a JSON Schema per topic (`SCHEMAS`, documented in the README,
"Flight logs"). Chunks are closed and the file flushed every `flush_every_s` (1 s): a process
killed with SIGKILL leaves every chunk up to the last flush on disk, and `logs.reader.recover`
rebuilds such a file into a complete one. The configuration and the world (its triangles)
are written into the file at the start, so a log is self-contained.

Time: MCAP's log_time is nanoseconds; here it is the flight's monotonic seconds since its
start (t_s), and the wall-clock start is in the `flight` metadata.
"""

from __future__ import annotations

import json
import math
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from logs.foxglove import SCHEMAS as FOXGLOVE_SCHEMAS
from logs.foxglove import world_scene

PROFILE = "groundstation"
LIBRARY = "groundstation logs.recorder"

_NUM = {"type": "number"}
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
_NUMS = {"type": "array", "items": _NUM}
_OPT = {"type": ["array", "null"], "items": _NUM}


def _obj(props: dict[str, object], title: str) -> dict[str, object]:
    return {"type": "object", "title": title, "properties": props}


# topic: (schema name, JSON Schema). The data channels; "/summary" closes every log.
SCHEMAS: dict[str, tuple[str, dict[str, object]]] = {
    "/operator": (
        "groundstation.OperatorInput",
        _obj(
            {
                "t_s": _NUM,
                "u": _NUMS,
                "sticks": _OPT,
                "yaw_rate_rad_s": _NUM,
                "input_age_s": {"type": ["number", "null"]},
            },
            "the operator's input in the model's units, and the sticks it came from",
        ),
    ),
    "/command": (
        "groundstation.Command",
        _obj(
            {
                "t_s": _NUM,
                "action": {"type": "string"},
                "u": _OPT,
                "reason": {"type": "string"},
                "override": _NUM,
                "avoidance": {"type": "boolean"},
            },
            "what was sent: the policy's action, input and why",
        ),
    ),
    "/decision": (
        "groundstation.Decision",
        _obj(
            {
                "t_s": _NUM,
                "status": {"type": ["string", "null"]},
                "u_operator": _NUMS,
                "u_safe": _OPT,
                "n_constraints": {"type": ["integer", "null"]},
                "filter_ms": _NUM,
                "heading_rad": _NUM,
                "disturbance_m_s2": _OPT,
            },
            "the safety filter's decision for the tick (disturbance_m_s2: the model's error it "
            "predicted with, world ENU, null without a disturbance observer)",
        ),
    ),
    "/state": (
        "groundstation.State",
        _obj(
            {
                "t_s": _NUM,
                "x": _NUMS,
                "yaw_rad": _NUM,
                "position_sd_m": _VEC3,
                "position_age_s": _NUM,
                "velocity_age_s": {"type": ["number", "null"]},
                "clearance_m": {"type": ["number", "null"]},
            },
            "the estimated state the filter was given",
        ),
    ),
    "/pose": (
        "groundstation.Pose",
        _obj(
            {
                "t_s": _NUM,
                "capture_t_s": _NUM,
                "position_m": _VEC3,
                "attitude_xyzw": _OPT,
                "source": {"type": "string"},
                "seq": {"type": ["integer", "null"]},
            },
            "a raw pose sample, ENU, as its source delivered it",
        ),
    ),
    "/telemetry": (
        "groundstation.Telemetry",
        _obj(
            {
                "t_s": _NUM,
                "flight_state": {"type": "string"},
                "position_m": _OPT,
                "velocity_m_s": _OPT,
                "attitude_xyzw": _OPT,
                "battery_pct": {"type": ["number", "null"]},
            },
            "the vehicle's own report",
        ),
    ),
    "/health": (
        "groundstation.Health",
        _obj(
            {
                "t_s": _NUM,
                "position_age_s": {"type": ["number", "null"]},
                "velocity_age_s": {"type": ["number", "null"]},
                "input_age_s": {"type": ["number", "null"]},
                "link": {"type": "string"},
            },
            "how old every input is at the tick",
        ),
    ),
    "/events": (
        "groundstation.Event",
        _obj({"t_s": _NUM, "event": {"type": "string"}}, "take-off, landing, failsafes, ..."),
    ),
    "/summary": (
        "groundstation.Summary",
        _obj({"finished": {"type": "string"}}, "the flight's summary, written at its end"),
    ),
}


SCHEMAS.update(FOXGLOVE_SCHEMAS)


class RecorderError(OSError):
    """The log cannot be written where it was asked (the message names the path)."""


@dataclass
class RecorderStats:
    recorded: int = 0
    dropped: int = 0
    written: int = 0
    flushes: int = 0
    write_errors: int = 0


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [_jsonable(x) for x in v.tolist()]
    if isinstance(v, np.floating | float):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    return v


class FlightRecorder:
    """Writes `path` (its folder is made; None: no file). metadata: name -> {str: str} tables
    written at the start (the configuration, the vehicle); world_triangles (N, 3, 3): the
    world, as an attachment `world.json`. live: a logs.live.LiveServer that the writer thread
    also sends every message to (`fly --live`), stamped with the wall clock; it is started by
    open() and stopped by close()."""

    def __init__(
        self,
        path: str | Path | None,
        *,
        metadata: dict[str, dict[str, str]] | None = None,
        world_name: str = "",
        world_triangles: np.ndarray | None = None,
        flush_every_s: float = 1.0,
        queue_max: int = 20000,
        live: Any = None,
    ) -> None:
        self.path = Path(path) if path is not None else None
        self.live = live
        self._started_ns = 0
        self._scene = b""
        self.metadata = metadata or {}
        self.world_name = world_name
        self.world_triangles = world_triangles
        self.flush_every_s = flush_every_s
        self.stats = RecorderStats()
        self._queue: queue.Queue[tuple[str, float, Any] | None] = queue.Queue(queue_max)
        self._thread: threading.Thread | None = None
        self._file: Any = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self.error: str | None = None

    def open(self) -> None:
        """Create the file, start the live server and the writer thread (before the flight:
        this touches the disk and binds a port)."""
        wall = time.time()
        self._started_ns = round(wall * 1e9)
        if self.world_triangles is not None:
            self._scene = json.dumps(world_scene(0.0, self.world_triangles)).encode()
        if self.path is not None:
            self._open_file(wall)
        if self.live is not None:
            self.live.start(SCHEMAS)
            if self._scene:
                self.live.publish("/scene", self._started_ns, self._scene)
        self._thread = threading.Thread(target=self._run, name="mcap writer", daemon=True)
        self._thread.start()

    def _open_file(self, wall: float) -> None:
        assert self.path is not None
        try:
            self.path = self.path.resolve()  # (a summary names it from anywhere)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecorderError(
                f"cannot write the log {self.path}: {exc.strerror or exc}"
            ) from None
        w = Writer(self._file, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library=LIBRARY)
        for topic, (name, schema) in SCHEMAS.items():
            sid = w.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = w.register_channel(topic, "json", sid)
        w.add_metadata("flight", {"started_unix_s": f"{wall:.3f}", "world": self.world_name})
        for name, table in self.metadata.items():
            w.add_metadata(name, {k: str(v) for k, v in table.items()})
        if self.world_triangles is not None:
            world = {
                "name": self.world_name,
                "triangles": np.round(self.world_triangles, 6).tolist(),
            }
            w.add_attachment(0, 0, "world.json", "application/json", json.dumps(world).encode())
            w.add_message(self._channels["/scene"], 0, self._scene, 0)
        w.flush()  # type: ignore[no-untyped-call]
        self._writer = w

    def record(self, topic: str, t_s: float, payload: dict[str, Any]) -> bool:
        """Queue a message (from the loop: never blocks); False when it was dropped."""
        if self._thread is None or topic not in SCHEMAS:
            self.stats.dropped += 1
            return False
        try:
            self._queue.put_nowait((topic, t_s, payload))
        except queue.Full:
            self.stats.dropped += 1
            return False
        self.stats.recorded += 1
        return True

    def _run(self) -> None:
        w = self._writer
        live = self.live
        next_flush = time.monotonic() + self.flush_every_s
        while True:
            timeout = max(0.0, next_flush - time.monotonic())
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                item = ()  # type: ignore[assignment]
            if item is None:
                break
            if item:
                topic, t_s, payload = item
                try:
                    data = json.dumps(_jsonable(payload)).encode()
                    ns = max(0, round(t_s * 1e9))
                    if w is not None:
                        w.add_message(self._channels[topic], ns, data, ns)
                    if live is not None:
                        live.publish(topic, self._started_ns + ns, data)
                    self.stats.written += 1
                except (OSError, ValueError, TypeError) as exc:
                    self.stats.write_errors += 1
                    self.error = f"{type(exc).__name__}: {exc}"
            if time.monotonic() >= next_flush:
                try:
                    if w is not None:  # the chunk closed and on disk: a SIGKILL loses at most this
                        w.flush()  # type: ignore[no-untyped-call]
                    if live is not None and self._scene:  # for a viewer that connected since
                        live.publish("/scene", time.time_ns(), self._scene)
                    self.stats.flushes += 1
                except OSError as exc:
                    self.stats.write_errors += 1
                    self.error = f"{type(exc).__name__}: {exc}"
                next_flush = time.monotonic() + self.flush_every_s

    def close(self) -> None:
        """Write what is queued, the summary section and the footer; close the file."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        if self._writer is not None:
            self._writer.finish()  # type: ignore[no-untyped-call]
            self._writer = None
        if self._file is not None:
            self._file.close()
            self._file = None
        if self.live is not None:
            self.live.stop()


def filter_table(flt: Any) -> dict[str, str]:
    """The filter a flight flew with, as the log's `filter` metadata: its model (name,
    parameters, input bounds) and its configuration, all JSON; what `logs.replay` rebuilds
    it from."""
    import dataclasses

    model = flt.model
    params = getattr(model, "params", None)
    return {
        "model": model.name,
        "params": json.dumps(dataclasses.asdict(params) if params is not None else {}),
        "u_min": json.dumps(_jsonable(model.u_min)),
        "u_max": json.dumps(_jsonable(model.u_max)),
        "config": json.dumps(_jsonable(dataclasses.asdict(flt.config))),
    }


def log_name(vehicle: str, started_unix_s: float | None = None) -> str:
    """The file name of a flight's log: its start time (UTC) and its vehicle."""
    t = time.gmtime(started_unix_s if started_unix_s is not None else time.time())
    head = vehicle.split("?")[0].replace("://", "-").replace(":", "-").replace("/", "-")
    safe = "".join(c if c.isalnum() or c in "-_." else "-" for c in head).strip("-")
    return time.strftime("%Y%m%d-%H%M%S", t) + f"_{safe or 'vehicle'}.mcap"
