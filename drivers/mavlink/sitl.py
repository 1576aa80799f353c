"""The SITL vehicle on a real link: the vehicle core behind `tcp:` (a TCP server, as ArduPilot's
SITL listens on 5760), `udpout:` (sending to a ground station) or `udpin:` (listening).
Simulated time runs `speedup` times the loop's clock."""

from __future__ import annotations

import asyncio
import time

from drivers.aio import stop_task
from drivers.mavlink.codec import MavCodec
from drivers.mavlink.transport import Link, parse_endpoint
from drivers.mavlink.vehicle import SitlVehicleCore


class SitlServer:
    """Serves `core` on `listen`; with `key`, signs what it sends and rejects unsigned or
    wrongly signed messages (counted in `dropped`)."""

    def __init__(
        self,
        core: SitlVehicleCore,
        listen: str = "tcp:127.0.0.1:5760",
        *,
        key: bytes | None = None,
        speedup: float = 1.0,
        tick_s: float = 0.01,
    ) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.core = core
        self.endpoint = parse_endpoint(listen)
        self.key = key
        self.speedup = speedup
        self.tick_s = tick_s
        cfg = core.config
        self.encoder = MavCodec(cfg.system_id, cfg.component_id, key=key, wall_time_s=time.time())
        self._decoders: dict[object, MavCodec] = {}
        self._link = Link(self.endpoint, self._on_data)
        self._task: asyncio.Task[None] | None = None
        self._t0 = 0.0

    def now(self) -> float:
        """Simulated time, s."""
        return (asyncio.get_running_loop().time() - self._t0) * self.speedup

    @property
    def dropped(self) -> dict[str, int]:
        total: dict[str, int] = {}
        for d in self._decoders.values():
            for k, v in d.dropped.items():
                total[k] = total.get(k, 0) + v
        return total

    @property
    def port(self) -> int:
        return self._link.local_port

    def _on_data(self, data: bytes, peer: object) -> bool:
        key = peer  # one decoder per TCP connection or UDP address
        dec = self._decoders.get(key)
        if dec is None:
            cfg = self.core.config
            dec = MavCodec(cfg.system_id, cfg.component_id, key=self.key, wall_time_s=time.time())
            self._decoders[key] = dec
        now = self.now()
        msgs = dec.decode(data, datagram=self.endpoint.kind in ("udpin", "udpout"))
        for msg in msgs:
            self.core.handle(msg, now)
        return bool(msgs)

    async def start(self) -> int:
        loop = asyncio.get_running_loop()
        self._t0 = loop.time() - self.core.vehicle.t_s / self.speedup
        await self._link.open(listen_tcp=True)
        self._task = asyncio.create_task(self._run(), name="sitl-vehicle")
        return self.port

    async def _run(self) -> None:
        while True:
            now = self.now()
            self.core.advance_to(now)
            self.encoder.set_time(time.time())
            for msg in self.core.messages_to_send(now):
                self._link.send(self.encoder.encode(msg))
            wait = (min(self.core.get_timer(), now + self.tick_s) - self.now()) / self.speedup
            await asyncio.sleep(max(0.0, wait))

    async def close(self) -> None:
        await stop_task(self._task)
        self._task = None
        await self._link.close()
