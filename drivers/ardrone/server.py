"""The AR.Drone emulator on real UDP sockets: the emulator core behind an AT port and a
navdata port, in real time (simulated time = the loop's clock since start)."""

from __future__ import annotations

import asyncio

from drivers.aio import stop_task
from drivers.ardrone import codec
from drivers.ardrone.emulator import ArDroneEmulatorCore


class _Port(asyncio.DatagramProtocol):
    def __init__(self, server: ArDroneEmulator, navdata: bool) -> None:
        self.server = server
        self.navdata = navdata

    def datagram_received(self, data: bytes, addr: tuple[str | int, ...]) -> None:
        now = self.server.now()
        core = self.server.core
        if self.navdata:
            self.server.navdata_client = (str(addr[0]), int(addr[1]))
            core.receive_navdata_request(data, now)
        else:
            core.receive_at(data, now)


class ArDroneEmulator:
    """Serves `core` on host:at_port (AT) and host:navdata_port (navdata; packets go to
    wherever the last datagram to that port came from). Ports 0 pick free ones; `start()`
    returns the ports bound."""

    def __init__(
        self,
        core: ArDroneEmulatorCore,
        host: str = "127.0.0.1",
        at_port: int = codec.AT_PORT,
        navdata_port: int = codec.NAVDATA_PORT,
        tick_s: float = 0.005,
    ) -> None:
        self.core = core
        self.host = host
        self.at_port = at_port
        self.navdata_port = navdata_port
        self.tick_s = tick_s
        self.navdata_client: tuple[str, int] | None = None
        self._t0 = 0.0
        self._at: asyncio.DatagramTransport | None = None
        self._nav: asyncio.DatagramTransport | None = None
        self._task: asyncio.Task[None] | None = None

    def now(self) -> float:
        return asyncio.get_running_loop().time() - self._t0

    async def start(self) -> tuple[int, int]:
        loop = asyncio.get_running_loop()
        self._t0 = loop.time() - self.core.vehicle.t_s
        self._at, _ = await loop.create_datagram_endpoint(
            lambda: _Port(self, False), local_addr=(self.host, self.at_port)
        )
        try:
            self._nav, _ = await loop.create_datagram_endpoint(
                lambda: _Port(self, True), local_addr=(self.host, self.navdata_port)
            )
        except OSError:
            self._at.close()
            raise
        self.at_port = int(self._at.get_extra_info("sockname")[1])
        self.navdata_port = int(self._nav.get_extra_info("sockname")[1])
        self._task = asyncio.create_task(self._run(), name="ardrone-emulator")
        return self.at_port, self.navdata_port

    async def _run(self) -> None:
        assert self._nav is not None
        while True:
            now = self.now()
            self.core.advance_to(now)
            if self.navdata_client is not None:
                for packet in self.core.navdata_to_send(now):
                    self._nav.sendto(packet, self.navdata_client)
            wait = min(self.core.get_timer(), now + self.tick_s) - self.now()
            await asyncio.sleep(max(0.0, wait))

    async def serve_forever(self) -> None:
        """Run until cancelled."""
        if self._task is None:
            await self.start()
        assert self._task is not None
        await self._task

    async def close(self) -> None:
        await stop_task(self._task)
        self._task = None
        for tr in (self._at, self._nav):
            if tr is not None:
                tr.close()
        self._at = self._nav = None
