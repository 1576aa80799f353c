"""A NatNet server (what Motive is to a client), to try everything without Motive.

`NatNetServerCore` is pure: it answers the command channel (CONNECT and DISCOVERY with
SERVERINFO, REQUEST_MODELDEF with the rigid bodies, REQUEST "FrameRate", ECHOREQUEST,
KEEPALIVE; an unknown request with UNRECOGNIZED_REQUEST, as Motive does) and makes the frame
for a moment from a pose function (ENU in, Motive's Y-up on the wire) or replays captured
frames as they were. `NatNetServer` serves it on UDP: frames to the multicast group and to
every unicast client that connected or kept alive in the last `unicast_timeout_s`.
"""

from __future__ import annotations

import asyncio
import math
import socket
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from drivers.aio import stop_task
from drivers.natnet import codec
from drivers.natnet.codec import MessageId, NatNetDecodeError, Version
from drivers.pose import DatagramInbox

FloatArray = np.ndarray


@dataclass(frozen=True)
class BodyPose:
    """A rigid body at a moment, in ENU: position (3,), attitude [x, y, z, w]; tracked False
    streams it with its tracking-valid flag clear."""

    id: int
    position_m: FloatArray
    attitude_xyzw: FloatArray
    tracked: bool = True


def enu_to_motive(p: FloatArray, q: FloatArray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The inverse of codec.motive_to_enu (Y up): Motive x = x, y = z, z = -y."""
    return (float(p[0]), float(p[2]), float(-p[1])), (
        float(q[0]),
        float(q[2]),
        float(-q[1]),
        float(q[3]),
    )


class NatNetServerCore:
    """bodies: id to name (the model definitions); poses(t) the bodies at server time t."""

    def __init__(
        self,
        bodies: dict[int, str],
        poses: Callable[[float], Sequence[BodyPose]] | None = None,
        *,
        version: Version = codec.V3_0,
        rate_hz: float = 120.0,
        clock_hz: int = 10_000_000,
        latency_s: float = 0.004,
        data_port: int = 1511,
        multicast: str | None = "239.255.42.99",
        replay: Sequence[bytes] = (),
    ) -> None:
        if poses is None and not replay:
            raise ValueError("a NatNet server needs a pose function or frames to replay")
        self.bodies = bodies
        self.poses = poses
        self.version = version
        self.rate_hz = rate_hz
        self.clock_hz = clock_hz
        self.latency_s = latency_s
        self.data_port = data_port
        self.multicast = multicast
        self.replay = list(replay)
        self.frame_number = 0
        self.counts: Counter[str] = Counter()

    def server_info(self) -> bytes:
        info = codec.ServerInfo(
            "Motive",
            Version(3, 1) if self.version.major >= 4 else Version(2, 1),
            self.version,
        )
        if self.version.major >= 3:
            info = codec.ServerInfo(
                info.app_name,
                info.app_version,
                info.natnet_version,
                self.clock_hz,
                self.data_port,
                self.multicast is not None,
                self.multicast or "0.0.0.0",
            )
        return codec.encode_server_info(info)

    def on_command(self, data: bytes, now: float) -> tuple[list[bytes], bool]:
        """The replies to a command datagram, and whether its sender is now a unicast client
        (a CONNECT or KEEPALIVE to a server that streams unicast)."""
        self.counts["commands"] += 1
        try:
            msg_id, _ = codec.header(data)
            msg = codec.decode(data, self.version)
        except NatNetDecodeError as exc:
            self.counts[f"bad_{exc.reason}"] += 1
            return [], False
        if msg_id in (MessageId.CONNECT, MessageId.DISCOVERY):
            return [self.server_info()], msg_id == MessageId.CONNECT and self.multicast is None
        if msg_id == MessageId.KEEPALIVE:
            return [], self.multicast is None
        if msg_id == MessageId.REQUEST_MODELDEF:
            descs = [
                codec.RigidBodyDescription(name, bid, -1, (0.0, 0.0, 0.0))
                for bid, name in sorted(self.bodies.items())
            ]
            return [codec.encode_modeldef(descs, self.version)], False
        if isinstance(msg, codec.Request):
            if msg.text == "FrameRate":
                return [codec.encode_response(np.float32(self.rate_hz).tobytes())], False
            return [codec.encode_simple(MessageId.UNRECOGNIZED_REQUEST)], False
        if isinstance(msg, codec.EchoRequest):
            stamp = int(now * self.clock_hz)
            return [codec.encode_echo_response(msg.client_stamp, stamp)], False
        self.counts[f"ignored_{msg_id}"] += 1
        return [], False

    def frame(self, now: float) -> bytes:
        """The frame for server time now (the next captured one when replaying)."""
        if self.replay:
            packet = self.replay[self.frame_number % len(self.replay)]
            self.frame_number += 1
            return packet
        assert self.poses is not None
        self.frame_number += 1
        bodies = []
        for b in self.poses(now):
            p, q = enu_to_motive(np.asarray(b.position_m), np.asarray(b.attitude_xyzw))
            bodies.append(codec.RigidBody(b.id, p, q, 0.0005, b.tracked))  # type: ignore[arg-type]
        ticks = int(now * self.clock_hz)
        lat = int(self.latency_s * self.clock_hz)
        frame = codec.Frame(
            frame_number=self.frame_number,
            rigid_bodies=tuple(bodies),
            timestamp_s=now,
            mid_exposure=ticks - lat,
            data_received=ticks - lat // 4,
            transmit=ticks,
        )
        return codec.encode_frame(frame, self.version)


def read_lenprefixed(data: bytes) -> list[bytes]:
    """Datagrams stored as uint32-LE length then bytes (the fixtures' capture format);
    ValueError naming the offset where it stops making sense."""
    out = []
    pos = 0
    while pos < len(data):
        if pos + 4 > len(data):
            raise ValueError(f"a length cut short at offset {pos}")
        n = int.from_bytes(data[pos : pos + 4], "little")
        if n == 0 or pos + 4 + n > len(data):
            raise ValueError(f"a datagram of {n} bytes at offset {pos} runs past the end")
        out.append(data[pos + 4 : pos + 4 + n])
        pos += 4 + n
    return out


class NatNetServer:
    """Serves `core` on host:command_port (0 picks a free port); frames at the core's rate to
    (multicast group, data_port) and to unicast clients. `start()` returns the command port."""

    def __init__(
        self,
        core: NatNetServerCore,
        host: str = "127.0.0.1",
        command_port: int = 1510,
        unicast_timeout_s: float = 5.0,
    ) -> None:
        self.core = core
        self.host = host
        self.command_port = command_port
        self.unicast_timeout_s = unicast_timeout_s
        self.clients: dict[tuple[str, int], float] = {}
        self.frames_sent = 0
        self._command: asyncio.DatagramTransport | None = None
        self._multicast: socket.socket | None = None
        self._task: asyncio.Task[None] | None = None
        self._t0 = 0.0

    def now(self) -> float:
        return asyncio.get_running_loop().time() - self._t0

    async def start(self) -> int:
        loop = asyncio.get_running_loop()
        self._t0 = loop.time()
        self._command, _ = await loop.create_datagram_endpoint(
            lambda: DatagramInbox(self._on_command, self.core.counts),
            local_addr=(self.host, self.command_port),
        )
        port = int(self._command.get_extra_info("sockname")[1])
        if self.core.multicast is not None:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(self.host))
            s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            ttl = 0 if self.host.startswith("127.") else 1  # loopback stays on this machine
            s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, ttl)
            s.setblocking(False)
            self._multicast = s
        self._task = asyncio.create_task(self._stream(), name="natnet frames")
        return port

    def _on_command(self, data: bytes, addr: tuple[str | int, ...]) -> None:
        replies, client = self.core.on_command(data, self.now())
        sender = (str(addr[0]), int(addr[1]))
        if client:
            self.clients[sender] = self.now()
        assert self._command is not None
        for r in replies:
            self._command.sendto(r, sender)

    async def _stream(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.core.rate_hz
        nxt = loop.time()
        while True:
            nxt += period
            await asyncio.sleep(max(0.0, nxt - loop.time()))
            if loop.time() - nxt > 10 * period:
                nxt = loop.time()  # after a stall: keep the rate, do not burst
            now = self.now()
            packet = self.core.frame(now)
            if self._multicast is not None and self.core.multicast is not None:
                try:
                    self._multicast.sendto(packet, (self.core.multicast, self.core.data_port))
                except OSError:
                    self.core.counts["multicast_send_failed"] += 1
            for addr, seen in list(self.clients.items()):
                if now - seen > self.unicast_timeout_s:
                    del self.clients[addr]
                    continue
                assert self._command is not None
                self._command.sendto(packet, addr)
            self.frames_sent += 1

    async def close(self) -> None:
        await stop_task(self._task)
        self._task = None
        if self._command is not None:
            self._command.close()
            self._command = None
        if self._multicast is not None:
            self._multicast.close()
            self._multicast = None


def circle_poses(
    body_id: int, centre_m: Sequence[float], radius_m: float = 1.0, period_s: float = 10.0
) -> Callable[[float], list[BodyPose]]:
    """A body flying a horizontal circle, facing along its path: a pose stream to try a
    client on."""
    cx, cy, cz = (float(v) for v in centre_m)

    def poses(t: float) -> list[BodyPose]:
        a = 2 * math.pi * t / period_s
        p = np.array([cx + radius_m * math.cos(a), cy + radius_m * math.sin(a), cz])
        yaw = a + math.pi / 2
        q = np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])
        return [BodyPose(body_id, p, q)]

    return poses
