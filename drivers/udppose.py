"""A pose stream over plain UDP, in a format any language can send.

URI: ``udp://[HOST:]PORT[?allow=ADDR,ADDR...]``: listen on HOST (default 0.0.0.0, every
interface) and PORT; with `allow`, datagrams from any other address are rejected and counted
(`rejected_sender`). Without it every sender is heard: name yours on a shared network.

Each datagram is one pose, little-endian binary (80 bytes), or JSON text:

| offset | type | field |
| ---: | --- | --- |
| 0 | 4 bytes | magic `GSP1` |
| 4 | uint32 | seq: counts up by one a pose (wraps at 2^32) |
| 8 | float64 | stamp_s: the sender's own clock (recorded, never compared with ours) |
| 16 | float32 | age_s: how old the measurement was when sent (0 when unknown) |
| 20 | uint32 | flags: bit 0 set when the attitude is given |
| 24 | 3 x float64 | position x, y, z: metres, world ENU (x east, y north, z up) |
| 48 | 4 x float64 | attitude x, y, z, w: body FLU to world ENU (ignored unless flag 0) |

JSON: a datagram whose first byte is `{`, one object per line (the last one counts), e.g.
`{"seq": 7, "p": [1.0, 2.0, 0.5], "q": [0, 0, 0, 1], "age": 0.004, "t": 12.5}` (`q`, `age`,
`t` optional).

A sequence number equal to the last one (`duplicate`) or behind it (`out_of_order`) is
dropped: a pose never moves back in time. After `RESTART_AFTER` in a row behind, the sender
is taken to have restarted and its new numbering is followed (`restarts`); a repeated number
never is (a sender stuck on one pose must look stale, not fresh). A datagram that is
neither format, or whose values are not finite or not a unit quaternion, is counted by why
and dropped.
"""

from __future__ import annotations

import asyncio
import json
import math
import struct
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drivers.errors import DriverError, UriError
from drivers.pose import DatagramInbox, PoseSource
from drivers.types import PoseSample
from drivers.uri import Query, check_address

MAGIC = b"GSP1"
FLAG_ATTITUDE = 1
_FMT = struct.Struct("<4sIdfI3d4d")
SIZE = _FMT.size
RESTART_AFTER = 20


class PoseFormatError(ValueError):
    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class WirePose:
    seq: int
    position_m: tuple[float, float, float]
    attitude_xyzw: tuple[float, float, float, float] | None = None
    stamp_s: float = 0.0
    age_s: float = 0.0


def encode(p: WirePose) -> bytes:
    """The binary form (what a sender writes)."""
    q = p.attitude_xyzw or (0.0, 0.0, 0.0, 1.0)
    flags = FLAG_ATTITUDE if p.attitude_xyzw is not None else 0
    return _FMT.pack(MAGIC, p.seq & 0xFFFFFFFF, p.stamp_s, p.age_s, flags, *p.position_m, *q)


def encode_json(p: WirePose) -> bytes:
    obj: dict[str, object] = {"seq": p.seq, "p": list(p.position_m)}
    if p.attitude_xyzw is not None:
        obj["q"] = list(p.attitude_xyzw)
    if p.age_s:
        obj["age"] = p.age_s
    if p.stamp_s:
        obj["t"] = p.stamp_s
    return json.dumps(obj).encode() + b"\n"


def _vector(obj: dict[str, object], key: str, n: int) -> tuple[float, ...] | None:
    v = obj.get(key)
    if v is None:
        return None
    if not isinstance(v, list) or len(v) != n:
        raise PoseFormatError("json_field", f"{key!r} must be a list of {n} numbers")
    try:
        return tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise PoseFormatError("json_field", f"{key!r} must be a list of {n} numbers") from None


def decode(data: bytes) -> WirePose:
    """One datagram, either format; PoseFormatError with a reason otherwise."""
    if data[:1] == b"{":
        lines = [ln for ln in data.splitlines() if ln.strip()]
        try:
            obj = json.loads(lines[-1])
        except (ValueError, UnicodeDecodeError) as exc:
            raise PoseFormatError("json", str(exc)) from None
        if not isinstance(obj, dict):
            raise PoseFormatError("json", "a pose is a JSON object")
        seq = obj.get("seq")
        if not isinstance(seq, int) or isinstance(seq, bool) or not 0 <= seq < 2**32:
            raise PoseFormatError("json_field", "'seq' must be an integer in [0, 2^32)")
        p = _vector(obj, "p", 3)
        if p is None:
            raise PoseFormatError("json_field", "'p' (the position) is missing")
        q = _vector(obj, "q", 4)
        try:
            age = float(obj.get("age", 0.0))
            stamp = float(obj.get("t", 0.0))
        except (TypeError, ValueError):
            raise PoseFormatError("json_field", "'age' and 't' are numbers") from None
        return WirePose(seq, p, q, stamp, age)  # type: ignore[arg-type]
    if len(data) != SIZE:
        raise PoseFormatError("size", f"{len(data)} bytes; a binary pose is {SIZE}")
    magic, seq, stamp, age, flags, x, y, z, qx, qy, qz, qw = _FMT.unpack(data)
    if magic != MAGIC:
        raise PoseFormatError("magic", f"starts {magic!r}, not {MAGIC!r}")
    q = (qx, qy, qz, qw) if flags & FLAG_ATTITUDE else None
    return WirePose(seq, (x, y, z), q, stamp, age)


class PoseStream:
    """The pure receiving side: sequence order, value checks, counts. `take(data, now)`
    returns the PoseSample or None (counted)."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.counts: Counter[str] = Counter()
        self.last_seq: int | None = None
        self._behind = 0

    def take(self, data: bytes, now: float) -> PoseSample | None:
        self.counts["packets"] += 1
        try:
            w = decode(data)
        except PoseFormatError as exc:
            self.counts[f"bad_{exc.reason}"] += 1
            return None
        if self.last_seq is not None:
            step = (w.seq - self.last_seq) % 2**32
            if step == 0:
                # never taken as a restart: a sender stuck on one pose must look stale
                self.counts["duplicate"] += 1
                return None
            if step >= 2**31:
                self._behind += 1
                if self._behind < RESTART_AFTER:
                    self.counts["out_of_order"] += 1
                    return None
                self.counts["restarts"] += 1
        p = np.array(w.position_m, dtype=float)
        q = None if w.attitude_xyzw is None else np.array(w.attitude_xyzw, dtype=float)
        if not np.isfinite(p).all() or (q is not None and not np.isfinite(q).all()):
            self.counts["nonfinite"] += 1
            return None
        if q is not None:
            n = float(np.linalg.norm(q))
            if abs(n - 1.0) > 0.01:
                self.counts["bad_quaternion"] += 1
                return None
            q = q / n
        if not (math.isfinite(w.age_s) and 0.0 <= w.age_s < 1.0):
            self.counts["bad_age"] += 1
            return None
        self.last_seq = w.seq
        self._behind = 0
        return PoseSample(
            t_s=now,
            capture_t_s=now - w.age_s,
            position_m=p,
            attitude_xyzw=q,
            source=self.source,
            seq=w.seq,
            latency_s=w.age_s or None,
        )


@dataclass(frozen=True)
class UdpAddress:
    host: str
    port: int
    allow: tuple[str, ...] = ()


def parse_uri(uri: str) -> UdpAddress:
    q = Query(uri, "udp", {"allow"})
    netloc = q.parts.netloc
    if netloc.isdigit():
        host, port_text = "0.0.0.0", netloc
    else:
        host = q.parts.hostname or "0.0.0.0"
        try:
            port_num = q.parts.port
        except ValueError:
            raise UriError(f"{uri}: the port must be a number in 0-65535") from None
        if port_num is None:
            raise UriError(f"{uri}: no port (try udp://0.0.0.0:9000)")
        port_text = str(port_num)
        host = check_address(uri, "host", host)
    port = int(port_text)
    if not 0 <= port <= 65535:
        raise UriError(f"{uri}: port {port} is not in 0-65535")
    allow_text = q.text("allow")
    allow: tuple[str, ...] = ()
    if allow_text is not None:
        allow = tuple(check_address(uri, "allow", a) for a in allow_text.split(",") if a)
        if not allow:
            raise UriError(f"{uri}: allow is empty: give the senders' addresses")
    return UdpAddress(host, port, allow)


class UdpPoseSource(PoseSource):
    scheme = "udp"

    def __init__(self, uri: str) -> None:
        super().__init__(uri)
        self.address = parse_uri(uri)
        self.stream = PoseStream("udp")
        self.counts = self.stream.counts
        # rehearse(): the newest pose's datagram, taken again by a stream of its own
        self._last_pose: bytes | None = None
        self._rehearsal = PoseStream("udp")
        self._transport: asyncio.DatagramTransport | None = None
        self.port: int | None = None
        self.senders: Counter[str] = Counter()

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self._transport, _ = await loop.create_datagram_endpoint(
                lambda: DatagramInbox(self._datagram, self.counts),
                local_addr=(self.address.host, self.address.port),
            )
        except OSError as exc:
            raise DriverError(
                f"{self.uri}: cannot listen on {self.address.host}:{self.address.port}: {exc}"
            ) from None
        self.port = int(self._transport.get_extra_info("sockname")[1])

    def _datagram(self, data: bytes, addr: tuple[str | int, ...]) -> None:
        sender = str(addr[0])
        if self.address.allow and sender not in self.address.allow:
            self.counts["packets"] += 1
            self.counts["rejected_sender"] += 1
            self.senders[f"rejected {sender}"] += 1
            return
        self.senders[sender] += 1
        sample = self.stream.take(data, asyncio.get_running_loop().time())
        if sample is not None:
            self._last_pose = data
            self._deliver(sample)

    def rehearse(self) -> None:
        if self._last_pose is not None:
            self._rehearsal.last_seq = None  # (its own sequence order: every one is new)
            self._rehearsal.take(self._last_pose, asyncio.get_running_loop().time())

    async def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def status(self) -> dict[str, object]:
        out = super().status()
        out.update(
            {
                "listening": f"{self.address.host}:{self.port}",
                "allow": list(self.address.allow) or "any",
                "senders": dict(self.senders),
                "last_seq": self.stream.last_seq,
            }
        )
        return out


def wire_pose(
    seq: int,
    position_m: Sequence[float] | np.ndarray,
    attitude_xyzw: Sequence[float] | np.ndarray | None = None,
    stamp_s: float = 0.0,
    age_s: float = 0.0,
) -> WirePose:
    return WirePose(
        seq,
        tuple(float(v) for v in position_m),  # type: ignore[arg-type]
        None if attitude_xyzw is None else tuple(float(v) for v in attitude_xyzw),  # type: ignore[arg-type]
        stamp_s,
        age_s,
    )
