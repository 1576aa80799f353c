"""Byte links for MAVLink, in pymavlink's connection-string grammar, over asyncio.

`udpin:HOST:PORT` listens on HOST:PORT and answers whoever last sent valid MAVLink to it;
`udpout:HOST:PORT` sends to HOST:PORT from a free local port and takes the replies;
`tcp:HOST:PORT` connects to a TCP server (as a ground station connects to ArduPilot's SITL on
5760) or, for a vehicle, listens there for any number of ground stations (`tcpin:` always
listens). A serial device `/dev/ttyUSB0,57600` (a telemetry radio, a flight controller's USB
port; POSIX only, raw 8N1 at the baud given, 115200 by default) is read with the event loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import termios
import tty
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from drivers.errors import DriverError, UriError

# (bytes, peer) -> whether they held valid MAVLink; peer identifies a stream. A UDP listener
# answers the last peer that sent valid MAVLink, so junk from elsewhere cannot steal the link.
OnData = Callable[[bytes, object], bool]


REDIAL_S = 1.0  # a dropped TCP link is dialled again this often


@dataclass(frozen=True)
class Endpoint:
    kind: str  # udpin, udpout, tcp, tcpin
    host: str
    port: int


BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)


def parse_endpoint(spec: str) -> Endpoint:
    """`udpin:HOST:PORT`, `udpout:HOST:PORT`, `tcp:HOST:PORT`, `tcpin:HOST:PORT`, or a serial
    device `/dev/ttyUSB0[,BAUD]` (baud 115200 by default, as pymavlink's) (pure)."""
    if spec.startswith("/"):
        device, _, baud_text = spec.partition(",")
        try:
            baud = int(baud_text) if baud_text else 115200
        except ValueError:
            raise UriError(f"{spec!r}: baud rate {baud_text!r} is not a number") from None
        if baud not in BAUD_RATES:
            raise UriError(f"{spec!r}: baud rate {baud} not one of {BAUD_RATES}")
        return Endpoint("serial", device, baud)
    kind, _, rest = spec.partition(":")
    kind = kind.lower()
    if kind in ("udp", "udpbcast"):
        kind = "udpin"
    if kind not in ("udpin", "udpout", "tcp", "tcpin"):
        if spec.upper().startswith("COM"):
            raise UriError(f"{spec!r}: Windows serial ports are not supported")
        raise UriError(
            f"{spec!r}: unknown link; known: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
            "tcpin:HOST:PORT, /dev/DEVICE[,BAUD]"
        )
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise UriError(f"{spec!r}: expected {kind}:HOST:PORT")
    try:
        port = int(port_text)
    except ValueError:
        raise UriError(f"{spec!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise UriError(f"{spec!r}: port {port} is not in 0-65535")
    return Endpoint(kind, host.strip("[]"), port)


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, link: Link) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: tuple[str | int, ...]) -> None:
        peer = (str(addr[0]), int(addr[1]))
        if self.link.on_data(data, peer) and self.link.endpoint.kind == "udpin":
            self.link.peer_addr = peer

    def error_received(self, exc: Exception) -> None:
        self.link.errors += 1


class Link:
    """An open byte link: `send(bytes)` to the peer(s), incoming bytes to `on_data`."""

    def __init__(self, endpoint: Endpoint, on_data: OnData) -> None:
        self.endpoint = endpoint
        self.on_data = on_data
        self.peer_addr: tuple[str, int] | None = None
        self.errors = 0
        self.local_port = 0
        self._udp: asyncio.DatagramTransport | None = None
        self._server: asyncio.Server | None = None
        self._writers: set[asyncio.StreamWriter] = set()
        self._tasks: set[asyncio.Task[None]] = set()
        self._fd: int | None = None
        self._client = False  # a TCP client: it dials again when the link drops
        self._closing = False
        self.reconnects = 0

    async def open(self, *, listen_tcp: bool = False) -> None:
        loop = asyncio.get_running_loop()
        e = self.endpoint
        try:
            if e.kind == "udpin":
                self._udp, _ = await loop.create_datagram_endpoint(
                    lambda: _Udp(self), local_addr=(e.host, e.port)
                )
                self.local_port = int(self._udp.get_extra_info("sockname")[1])
            elif e.kind == "udpout":
                self._udp, _ = await loop.create_datagram_endpoint(
                    lambda: _Udp(self), remote_addr=(e.host, e.port)
                )
                self.peer_addr = (e.host, e.port)
                self.local_port = int(self._udp.get_extra_info("sockname")[1])
            elif e.kind == "serial":
                self._open_serial()
            elif e.kind == "tcpin" or listen_tcp:
                self._server = await asyncio.start_server(self._serve, e.host, e.port)
                self.local_port = int(self._server.sockets[0].getsockname()[1])
            else:
                reader, writer = await asyncio.open_connection(e.host, e.port)
                self._client = True
                self._adopt(reader, writer)
        except OSError as exc:
            raise DriverError(f"{e.kind}:{e.host}:{e.port}: {exc.strerror or exc}") from exc

    def _open_serial(self) -> None:
        e = self.endpoint
        fd = os.open(e.host, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{e.port}")
            attrs[4] = attrs[5] = speed  # input and output speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (termios.error, OSError):
            os.close(fd)
            raise
        self._fd = fd
        asyncio.get_running_loop().add_reader(fd, self._serial_read)

    def _serial_read(self) -> None:
        assert self._fd is not None
        try:
            data = os.read(self._fd, 4096)
        except BlockingIOError:
            return
        except OSError:
            self.errors += 1
            return
        if data:
            self.on_data(data, self.endpoint.host)

    def _adopt(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writers.add(writer)
        task = asyncio.create_task(self._read(reader, writer), name="mavlink-tcp-read")
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._adopt(reader, writer)

    async def _read(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while data := await reader.read(4096):
                self.on_data(data, writer)
        except (ConnectionError, OSError):
            self.errors += 1
        finally:
            self._writers.discard(writer)
            writer.close()
            if self._client and not self._closing:
                # a TCP link to a vehicle that went away: dial again each second until it
                # answers (the vehicle's own failsafe flies it meanwhile)
                self._spawn(self._redial(), "mavlink-tcp-redial")

    def _spawn(self, coro: Any, name: str) -> None:
        task = asyncio.create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _redial(self) -> None:
        e = self.endpoint
        while not self._closing:
            await asyncio.sleep(REDIAL_S)
            try:
                reader, writer = await asyncio.open_connection(e.host, e.port)
            except OSError:
                continue
            self.reconnects += 1
            self._adopt(reader, writer)
            return

    def send(self, data: bytes) -> None:
        if self._fd is not None:
            try:
                os.write(self._fd, data)
            except (BlockingIOError, OSError):
                self.errors += 1  # a full or gone port: this message is lost, the next goes
            return
        if self._udp is not None:
            if self.endpoint.kind == "udpout":
                self._udp.sendto(data)
            elif self.peer_addr is not None:
                self._udp.sendto(data, self.peer_addr)
            return
        for w in list(self._writers):
            if w.is_closing():
                self._writers.discard(w)
            else:
                w.write(data)

    async def close(self) -> None:
        self._closing = True
        for t in list(self._tasks):
            t.cancel()
        for t in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError):
                await t
        for w in list(self._writers):
            w.close()
        self._writers.clear()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None
        if self._udp is not None:
            self._udp.close()
            self._udp = None
        if self._fd is not None:
            asyncio.get_running_loop().remove_reader(self._fd)
            os.close(self._fd)
            self._fd = None
