"""The NatNet pose source on real sockets: `natnet://SERVER[?...]` (grammar in
drivers.natnet.session).

One UDP socket talks to the server's command port (CONNECT, model definitions, keep-alives;
in unicast the frames come to it too); in multicast a second one, bound to the data port,
joins the group on the `local` interface (on the loopback interface when the server is on
this machine). Everything runs on the event loop: datagrams arrive through asyncio's
protocol callbacks, and a 10 Hz timer sends what the session says is due. Time is the loop's
monotonic clock.
"""

from __future__ import annotations

import asyncio
import ipaddress
import socket
import struct

from drivers.aio import stop_task
from drivers.errors import DriverError
from drivers.natnet.session import NatNetAddress, NatNetSession, parse_uri
from drivers.pose import DatagramInbox, PoseSource

TICK_S = 0.1


def join_group(sock: socket.socket, group: str, interface: str) -> None:
    mreq = struct.pack("=4s4s", socket.inet_aton(group), socket.inet_aton(interface))
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)


def _loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


class NatNetPoseSource(PoseSource):
    scheme = "natnet"

    def __init__(self, uri: str) -> None:
        super().__init__(uri)
        self.address: NatNetAddress = parse_uri(uri)
        self.session = NatNetSession(self.address)
        self.counts = self.session.counts
        # rehearse(): the newest frame's datagram, decoded again by a session of its own
        self._last_frame: bytes | None = None
        self._rehearsal = NatNetSession(self.address)
        self._command: asyncio.DatagramTransport | None = None
        self._data: asyncio.DatagramTransport | None = None
        self._task: asyncio.Task[None] | None = None
        self._server_addr: tuple[str, int] | None = None
        self._group_joined: str | None = None
        self._join_error: str | None = None
        self._pending_data: asyncio.Task[None] | None = None

    @classmethod
    def from_uri(cls, uri: str) -> NatNetPoseSource:
        return cls(uri)

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        a = self.address
        try:
            infos = await loop.getaddrinfo(a.server, a.command_port, type=socket.SOCK_DGRAM)
        except OSError as exc:
            raise DriverError(f"{self.uri}: cannot resolve {a.server}: {exc}") from None
        family, _, _, _, sockaddr = infos[0]
        self._server_addr = (str(sockaddr[0]), int(sockaddr[1]))
        local = a.local or ("::" if family == socket.AF_INET6 else "0.0.0.0")
        try:
            self._command, _ = await loop.create_datagram_endpoint(
                lambda: DatagramInbox(self._datagram, self.counts),
                local_addr=(local, 0),
                family=family,
            )
        except OSError as exc:
            raise DriverError(f"{self.uri}: cannot open the command socket: {exc}") from None
        self._tick()
        self._task = asyncio.create_task(self._run(), name=f"natnet {a.server}")

    def _datagram(self, data: bytes, addr: tuple[str | int, ...]) -> None:
        sample = self.session.on_packet(data, asyncio.get_running_loop().time())
        if sample is not None:
            self._last_frame = data
            self._deliver(sample)

    def rehearse(self) -> None:
        data = self._last_frame
        if data is None:
            return
        twin, session = self._rehearsal, self.session
        # what decoding a frame reads of the session; its counts and frame order its own
        twin.server, twin.version, twin.models = session.server, session.version, session.models
        twin.body_id, twin.last_frame = session.body_id, None
        twin.on_packet(data, asyncio.get_running_loop().time())

    def _tick(self) -> None:
        now = asyncio.get_running_loop().time()
        if self._command is not None and self._server_addr is not None:
            for packet in self.session.due(now):
                self._command.sendto(packet, self._server_addr)
        group = self.session.multicast_group
        if group is not None and self._group_joined != group and self.session.version:
            self._open_data(group)

    def _open_data(self, group: str) -> None:
        """Bind the data port and join the group (once the session knows both)."""
        if self._data is not None:
            self._data.close()
            self._data = None
        interface = self.address.local or (
            "127.0.0.1" if self._server_addr and _loopback(self._server_addr[0]) else "0.0.0.0"
        )
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if hasattr(socket, "SO_REUSEPORT"):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            sock.bind(("", self.session.data_port))
            join_group(sock, group, interface)
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            self.counts["multicast_join_failed"] += 1
            self._join_error = f"cannot join {group} on {interface}: {exc}"
            self._group_joined = group  # do not retry every tick; status() says why
            return
        loop = asyncio.get_running_loop()
        self._group_joined = group
        self._pending_data = loop.create_task(self._wrap_data(sock))

    async def _wrap_data(self, sock: socket.socket) -> None:
        loop = asyncio.get_running_loop()
        self._data, _ = await loop.create_datagram_endpoint(
            lambda: DatagramInbox(self._datagram, self.counts), sock=sock
        )

    async def _run(self) -> None:
        while True:
            await asyncio.sleep(TICK_S)
            self._tick()

    async def close(self) -> None:
        await stop_task(self._task)
        self._task = None
        await stop_task(self._pending_data)
        for t in (self._command, self._data):
            if t is not None:
                t.close()
        self._command = self._data = None

    def status(self) -> dict[str, object]:
        out = super().status()
        out.update(self.session.status())
        out["transport"] = (
            "unicast"
            if self.address.unicast
            else (
                f"multicast {self._group_joined}:{self.session.data_port}"
                if self._group_joined
                else "multicast (waiting for the server's group)"
            )
        )
        if self._join_error:
            out["error"] = self._join_error
        return out
