"""OptiTrack NatNet packets, decoded and encoded: pure, bytes in and values out.

Every NatNet datagram starts with a 4-byte header, uint16 message id then uint16 payload
length, little-endian like everything after it. The layouts follow NatNet's own description
(the SDK's PacketClient) for stream versions 2.5 to 4.1; what each version adds is named at
the place it is read. A frame's layout depends on the stream version, which a client learns
from the server's SERVERINFO (or is told).

Frames are Motive's: metres, Motive's world (Y up by default, Z up when Motive streams so),
quaternions [x, y, z, w]. `motive_to_enu` converts them to the project's frame (ENU, z up);
nothing else here converts anything.

A bad packet raises `NatNetDecodeError` with a short `reason` (`truncated`, `length`,
`count`, `trailing`, `message`, `version`, `string`) that a session counts; decoding never
allocates more than the packet can hold (a count larger than the bytes left is `count`).
"""

from __future__ import annotations

import enum
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

FloatArray = np.ndarray


class MessageId(enum.IntEnum):
    CONNECT = 0
    SERVERINFO = 1
    REQUEST = 2
    RESPONSE = 3
    REQUEST_MODELDEF = 4
    MODELDEF = 5
    REQUEST_FRAMEOFDATA = 6
    FRAMEOFDATA = 7
    MESSAGESTRING = 8
    DISCONNECT = 9
    KEEPALIVE = 10
    ECHOREQUEST = 12
    ECHORESPONSE = 13
    DISCOVERY = 14
    UNRECOGNIZED_REQUEST = 100


class NatNetDecodeError(ValueError):
    """A packet that cannot be what it says; `reason` is the short name a session counts."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True, order=True)
class Version:
    major: int
    minor: int
    build: int = 0
    revision: int = 0

    @classmethod
    def parse(cls, text: str) -> Version:
        """'3.0' or '4.1.0.0'; ValueError naming the text otherwise."""
        parts = text.strip().split(".")
        try:
            nums = [int(p) for p in parts]
        except ValueError:
            nums = []
        if not 2 <= len(nums) <= 4 or any(not 0 <= n <= 255 for n in nums):
            raise ValueError(f"a NatNet version is MAJOR.MINOR[.BUILD[.REVISION]], not {text!r}")
        nums += [0] * (4 - len(nums))
        return cls(*nums)

    def at_least(self, major: int, minor: int = 0) -> bool:
        return (self.major, self.minor) >= (major, minor)

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.build}.{self.revision}"


SUPPORTED_MIN = Version(2, 5)
V3_0 = Version(3, 0)
SUPPORTED_MAX = Version(4, 1, 255, 255)


@dataclass(frozen=True)
class ServerInfo:
    """SERVERINFO (and NatNet 2.x's reply to a ping, the same layout without the connection
    part). clock_hz: the server's high-resolution clock, which the frames' stamps count
    (NatNet 3.0 and later; None before)."""

    app_name: str
    app_version: Version
    natnet_version: Version
    clock_hz: int | None = None
    data_port: int | None = None
    multicast: bool | None = None
    multicast_address: str | None = None


@dataclass(frozen=True)
class Connect:
    """CONNECT or DISCOVERY from a client: its name and the versions it speaks."""

    app_name: str
    app_version: Version
    natnet_version: Version


@dataclass(frozen=True)
class RigidBodyDescription:
    name: str
    id: int
    parent_id: int
    offset_m: tuple[float, float, float]
    marker_positions_m: tuple[tuple[float, float, float], ...] = ()


@dataclass(frozen=True)
class ModelDef:
    """MODELDEF: the rigid bodies (name to id), the marker sets by name; `skipped` names the
    other datasets' kinds seen (skeletons' own bodies included in rigid_bodies)."""

    rigid_bodies: tuple[RigidBodyDescription, ...]
    marker_sets: tuple[tuple[str, tuple[str, ...]], ...] = ()
    skipped: tuple[str, ...] = ()

    def body_id(self, name: str) -> int | None:
        for rb in self.rigid_bodies:
            if rb.name == name:
                return rb.id
        return None


@dataclass(frozen=True)
class RigidBody:
    """One rigid body of a frame, in Motive's frame. tracking_valid: the body's params bit 0
    (NatNet 2.6 and later); None where the stream has no such flag."""

    id: int
    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    mean_error_m: float | None = None
    tracking_valid: bool | None = None


@dataclass(frozen=True)
class Frame:
    """FRAMEOFDATA. timestamp_s: seconds since the server's recording started; the stamps
    (NatNet 3.0 and later) count the server's clock (ServerInfo.clock_hz): mid_exposure when
    the cameras exposed, data_received when the server had the camera data, transmit when
    the frame was sent. latency_field: NatNet 2.x's float named "latency" in the SDK (None
    from 3.0); in every 2.x capture it holds the frame's timestamp, not a latency, so it is not
    used as one."""

    frame_number: int
    rigid_bodies: tuple[RigidBody, ...]
    skeleton_bodies: tuple[RigidBody, ...] = ()
    marker_sets: tuple[tuple[str, int], ...] = ()
    n_other_markers: int = 0
    n_labeled_markers: int = 0
    n_force_plates: int = 0
    n_devices: int = 0
    n_assets: int = 0
    latency_field: float | None = None
    timecode: int = 0
    timecode_sub: int = 0
    timestamp_s: float | None = None
    mid_exposure: int | None = None
    data_received: int | None = None
    transmit: int | None = None
    precision_timestamp: tuple[int, int] | None = None
    params: int | None = None

    @property
    def recording(self) -> bool | None:
        return None if self.params is None else bool(self.params & 1)

    @property
    def models_changed(self) -> bool | None:
        return None if self.params is None else bool(self.params & 2)

    def body(self, body_id: int) -> RigidBody | None:
        for rb in self.rigid_bodies:
            if rb.id == body_id:
                return rb
        return None

    def system_latency_s(self, clock_hz: int | None) -> float | None:
        """From the cameras' mid-exposure to the frame's transmission, in seconds (what the
        SDK's SampleClient prints as 'system latency'); None without the stamps or clock."""
        if not clock_hz or self.mid_exposure is None or self.transmit is None:
            return None
        if self.transmit < self.mid_exposure:
            return None
        return (self.transmit - self.mid_exposure) / clock_hz

    def software_latency_s(self, clock_hz: int | None) -> float | None:
        """From the server's having the camera data to the frame's transmission."""
        if not clock_hz or self.data_received is None or self.transmit is None:
            return None
        if self.transmit < self.data_received:
            return None
        return (self.transmit - self.data_received) / clock_hz


@dataclass(frozen=True)
class Request:
    text: str


@dataclass(frozen=True)
class Response:
    """RESPONSE: the payload as it came, with its readings (a 4-byte payload is an int32 or a
    float32: which one depends on the request, e.g. FrameRate is a float)."""

    payload: bytes

    @property
    def as_int(self) -> int | None:
        return struct.unpack("<i", self.payload)[0] if len(self.payload) == 4 else None

    @property
    def as_float(self) -> float | None:
        return struct.unpack("<f", self.payload)[0] if len(self.payload) == 4 else None

    @property
    def as_text(self) -> str:
        return self.payload.split(b"\0", 1)[0].decode("utf-8", "replace")


@dataclass(frozen=True)
class EchoRequest:
    client_stamp: int


@dataclass(frozen=True)
class EchoResponse:
    client_stamp: int
    server_stamp: int


@dataclass(frozen=True)
class Other:
    """A message this project does not interpret (KEEPALIVE, MESSAGESTRING, ...)."""

    message_id: int
    payload: bytes = field(repr=False)


Message = (
    ServerInfo
    | Connect
    | ModelDef
    | Frame
    | Request
    | Response
    | EchoRequest
    | EchoResponse
    | Other
)


class _Reader:
    __slots__ = ("data", "pos")

    def __init__(self, data: bytes, pos: int = 0) -> None:
        self.data = data
        self.pos = pos

    def left(self) -> int:
        return len(self.data) - self.pos

    def take(self, fmt: struct.Struct) -> tuple[object, ...]:
        end = self.pos + fmt.size
        if end > len(self.data):
            raise NatNetDecodeError(
                "truncated", f"needs {fmt.size} bytes at offset {self.pos}, has {self.left()}"
            )
        vals = fmt.unpack_from(self.data, self.pos)
        self.pos = end
        return vals

    def i32(self) -> int:
        return int(self.take(_I32)[0])  # type: ignore[call-overload]

    def u32(self) -> int:
        return int(self.take(_U32)[0])  # type: ignore[call-overload]

    def i16(self) -> int:
        return int(self.take(_I16)[0])  # type: ignore[call-overload]

    def u64(self) -> int:
        return int(self.take(_U64)[0])  # type: ignore[call-overload]

    def f32(self) -> float:
        return float(self.take(_F32)[0])  # type: ignore[arg-type]

    def f64(self) -> float:
        return float(self.take(_F64)[0])  # type: ignore[arg-type]

    def vec3(self) -> tuple[float, float, float]:
        x, y, z = self.take(_VEC3)
        return (float(x), float(y), float(z))  # type: ignore[arg-type]

    def count(self, item_bytes: int, what: str) -> int:
        """A count whose items take at least item_bytes each: `count` when the packet cannot
        hold that many."""
        n = self.i32()
        if n < 0 or n * item_bytes > self.left():
            raise NatNetDecodeError(
                "count", f"{what} count {n} at offset {self.pos - 4} does not fit the packet"
            )
        return n

    def cstring(self) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise NatNetDecodeError("string", f"no NUL after the string at offset {self.pos}")
        raw = self.data[self.pos : end]
        self.pos = end + 1
        return raw.decode("utf-8", "replace")

    def fixed_string(self, size: int) -> str:
        if self.left() < size:
            raise NatNetDecodeError("truncated", f"a {size}-byte name at offset {self.pos}")
        raw = self.data[self.pos : self.pos + size]
        self.pos += size
        return raw.split(b"\0", 1)[0].decode("utf-8", "replace")

    def version(self) -> Version:
        a, b, c, d = self.take(_VER)
        return Version(int(a), int(b), int(c), int(d))  # type: ignore[call-overload]

    def skip(self, n: int, what: str) -> None:
        if n < 0 or n > self.left():
            raise NatNetDecodeError("count", f"{what}: {n} bytes at offset {self.pos}")
        self.pos += n


_HDR = struct.Struct("<HH")
_I32 = struct.Struct("<i")
_U32 = struct.Struct("<I")
_I16 = struct.Struct("<h")
_U64 = struct.Struct("<Q")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
_VEC3 = struct.Struct("<fff")
_RB = struct.Struct("<i3f4f")
_VER = struct.Struct("<4B")
NAME_FIELD = 256
_KNOWN_IDS = frozenset(int(m) for m in MessageId)


def header(packet: bytes) -> tuple[int, bytes]:
    """(message id, payload); NatNetDecodeError when the header's length is not the
    datagram's."""
    if len(packet) < 4:
        raise NatNetDecodeError("truncated", f"{len(packet)} bytes, a header is 4")
    msg_id, n = _HDR.unpack_from(packet)
    if n != len(packet) - 4:
        raise NatNetDecodeError(
            "length", f"the header says {n} payload bytes, the datagram has {len(packet) - 4}"
        )
    return msg_id, packet[4:]


def decode(packet: bytes, version: Version | None = None) -> Message:
    """One datagram. A FRAMEOFDATA or MODELDEF needs the stream's version (NatNetDecodeError
    `version` without it)."""
    msg_id, payload = header(packet)
    r = _Reader(payload)
    if msg_id == MessageId.SERVERINFO:
        return _server_info(r)
    if msg_id in (MessageId.CONNECT, MessageId.DISCOVERY):
        name = r.fixed_string(NAME_FIELD)
        app = r.version()
        nat = r.version()
        return Connect(name, app, nat)
    if msg_id in (MessageId.FRAMEOFDATA, MessageId.MODELDEF):
        if version is None:
            raise NatNetDecodeError("version", "a frame or model before the server's version")
        if not SUPPORTED_MIN <= version <= SUPPORTED_MAX:
            raise NatNetDecodeError("version", f"NatNet {version} is not 2.5 to 4.1")
        if msg_id == MessageId.FRAMEOFDATA:
            return _frame(r, version)
        return _modeldef(r, version)
    if msg_id == MessageId.REQUEST:
        return Request(payload.split(b"\0", 1)[0].decode("utf-8", "replace"))
    if msg_id == MessageId.RESPONSE:
        return Response(bytes(payload))
    if msg_id == MessageId.ECHOREQUEST:
        return EchoRequest(r.u64())
    if msg_id == MessageId.ECHORESPONSE:
        return EchoResponse(r.u64(), r.u64())
    if msg_id in _KNOWN_IDS:
        return Other(msg_id, bytes(payload))
    raise NatNetDecodeError("message", f"unknown message id {msg_id}")


def _server_info(r: _Reader) -> ServerInfo:
    name = r.fixed_string(NAME_FIELD)
    app = r.version()
    nat = r.version()
    if r.left() == 0:  # NatNet 2.x: no connection info
        return ServerInfo(name, app, nat)
    clock = r.u64()
    port = int(r.take(struct.Struct("<H"))[0])  # type: ignore[call-overload]
    multicast = bool(r.take(struct.Struct("<B"))[0])
    a, b, c, d = r.take(_VER)
    return ServerInfo(name, app, nat, clock, port, multicast, f"{a}.{b}.{c}.{d}")


def _section_size(r: _Reader, v: Version) -> int | None:
    """NatNet 4.1 and later put each section's byte count after its item count."""
    if v.at_least(4, 1):
        return r.i32()
    return None


def _check_section(r: _Reader, start: int, size: int | None, what: str) -> None:
    if size is not None and r.pos - start != size:
        raise NatNetDecodeError(
            "count", f"the {what} section says {size} bytes, its items took {r.pos - start}"
        )


def _rigid_body(r: _Reader, v: Version) -> RigidBody:
    bid, x, y, z, qx, qy, qz, qw = r.take(_RB)
    if v.major < 3:  # NatNet 2.x: the body's markers inside the frame
        n = r.count(12, "rigid body marker")
        r.skip(12 * n, "marker positions")
        r.skip(8 * n, "marker ids and sizes")  # 2.x: ids (int32) then sizes (float32)
    err = r.f32()
    valid = None
    if v.at_least(2, 6):
        valid = bool(r.i16() & 1)
    return RigidBody(
        int(bid),  # type: ignore[call-overload]
        (float(x), float(y), float(z)),  # type: ignore[arg-type]
        (float(qx), float(qy), float(qz), float(qw)),  # type: ignore[arg-type]
        err,
        valid,
    )


def _rigid_bodies(r: _Reader, v: Version, what: str, sized: bool = True) -> tuple[RigidBody, ...]:
    n = r.count(_RB.size + 4, what)
    size = _section_size(r, v) if sized else None
    start = r.pos
    bodies = tuple(_rigid_body(r, v) for _ in range(n))
    _check_section(r, start, size, what)
    return bodies


def _channels(r: _Reader, what: str) -> None:
    """A force plate's or device's frame: id, then channels of float frames."""
    r.i32()
    for _ in range(r.count(4, f"{what} channel")):
        r.skip(4 * r.count(4, f"{what} sample"), f"{what} samples")


def _frame(r: _Reader, v: Version) -> Frame:
    frame_number = r.i32()

    n_sets = r.count(5, "marker set")
    size = _section_size(r, v)
    start = r.pos
    sets = []
    for _ in range(n_sets):
        name = r.cstring()
        n = r.count(12, "marker")
        r.skip(12 * n, "markers")
        sets.append((name, n))
    _check_section(r, start, size, "marker set")

    n_other = r.count(12, "other marker")
    size = _section_size(r, v)
    start = r.pos
    r.skip(12 * n_other, "other markers")
    _check_section(r, start, size, "other marker")

    bodies = _rigid_bodies(r, v, "rigid body")

    skeleton_bodies: list[RigidBody] = []
    if v.at_least(2, 1):
        n_sk = r.count(8, "skeleton")
        size = _section_size(r, v)
        start = r.pos
        for _ in range(n_sk):
            r.i32()
            skeleton_bodies.extend(_rigid_bodies(r, v, "skeleton body", sized=False))
        _check_section(r, start, size, "skeleton")

    n_assets = 0
    if v.at_least(4, 1):  # NatNet 4.1: assets (trained markersets), each bodies then markers
        n_assets = r.count(12, "asset")
        size = _section_size(r, v)
        start = r.pos
        for _ in range(n_assets):
            r.i32()
            for _ in range(r.count(_RB.size + 6, "asset body")):
                r.skip(_RB.size + 6, "asset body")  # id, pos, quat, error, params
            for _ in range(r.count(26, "asset marker")):
                r.skip(26, "asset marker")  # id, pos, size, params, residual
        _check_section(r, start, size, "asset")

    n_labeled = 0
    if v.at_least(2, 3):
        item = 20 + (2 if v.at_least(2, 6) else 0) + (4 if v.major >= 3 else 0)
        n_labeled = r.count(item, "labeled marker")
        size = _section_size(r, v)
        start = r.pos
        r.skip(item * n_labeled, "labeled markers")
        _check_section(r, start, size, "labeled marker")

    n_plates = 0
    if v.at_least(2, 9):
        n_plates = r.count(8, "force plate")
        size = _section_size(r, v)
        start = r.pos
        for _ in range(n_plates):
            _channels(r, "force plate")
        _check_section(r, start, size, "force plate")

    n_devices = 0
    if v.at_least(2, 11):
        n_devices = r.count(8, "device")
        size = _section_size(r, v)
        start = r.pos
        for _ in range(n_devices):
            _channels(r, "device")
        _check_section(r, start, size, "device")

    latency = r.f32() if v.major < 3 else None
    timecode = r.u32()
    timecode_sub = r.u32()
    # the timestamp: none in 2.5 (its capture ends at the timecode), a float in 2.6, a double
    # from 2.7
    timestamp = r.f64() if v.at_least(2, 7) else r.f32() if v.at_least(2, 6) else None
    stamps: tuple[int | None, int | None, int | None] = (None, None, None)
    if v.major >= 3:
        stamps = (r.u64(), r.u64(), r.u64())
    precision = (r.u32(), r.u32()) if v.at_least(4, 1) else None
    params = r.i16() if v.at_least(2, 6) else None
    eod = r.i32()
    if eod != 0:
        raise NatNetDecodeError("trailing", f"the end-of-data tag is {eod:#x}, not 0")
    if r.left():
        raise NatNetDecodeError("trailing", f"{r.left()} bytes after the end-of-data tag")
    return Frame(
        frame_number,
        bodies,
        tuple(skeleton_bodies),
        tuple(sets),
        n_other,
        n_labeled,
        n_plates,
        n_devices,
        n_assets,
        latency,
        timecode,
        timecode_sub,
        timestamp,
        *stamps,
        precision,
        params,
    )


_DATASET_KINDS = {
    0: "marker set",
    1: "rigid body",
    2: "skeleton",
    3: "force plate",
    4: "device",
    5: "camera",
    6: "asset",
}


def _rigid_body_description(r: _Reader, v: Version) -> RigidBodyDescription:
    name = r.cstring()
    bid = r.i32()
    parent = r.i32()
    offset = r.vec3()
    markers: tuple[tuple[float, float, float], ...] = ()
    if v.major >= 3:
        n = r.count(16, "rigid body description marker")
        markers = tuple(r.vec3() for _ in range(n))
        r.skip(4 * n, "marker active labels")
        if v.major >= 4:
            for _ in range(n):
                r.cstring()
    return RigidBodyDescription(name, bid, parent, offset, markers)


def _modeldef(r: _Reader, v: Version) -> ModelDef:
    bodies: list[RigidBodyDescription] = []
    sets: list[tuple[str, tuple[str, ...]]] = []
    skipped: list[str] = []
    for _ in range(r.count(4, "dataset")):
        kind = r.i32()
        size = _section_size(r, v)
        start = r.pos
        if kind == 0:
            name = r.cstring()
            sets.append((name, tuple(r.cstring() for _ in range(r.count(1, "marker name")))))
        elif kind == 1:
            bodies.append(_rigid_body_description(r, v))
        elif kind == 2:
            r.cstring()
            r.i32()
            for _ in range(r.count(20, "skeleton body")):
                bodies.append(_rigid_body_description(r, v))
        elif size is not None:  # NatNet 4.1: the byte count lets us step over any kind
            r.skip(size, f"a {_DATASET_KINDS.get(kind, f'kind {kind}')} dataset")
            skipped.append(_DATASET_KINDS.get(kind, f"kind {kind}"))
        else:
            # before 4.1 a force plate, device or camera has no byte count and we do not
            # read their layouts: what came before it is kept
            skipped.append(_DATASET_KINDS.get(kind, f"kind {kind}"))
            break
        _check_section(r, start, size, _DATASET_KINDS.get(kind, "dataset"))
    return ModelDef(tuple(bodies), tuple(sets), tuple(skipped))


# --- frames: Motive's world to ENU -----------------------------------------------------------


def motive_to_enu(
    position_m: Sequence[float], quaternion_xyzw: Sequence[float], up: str = "y"
) -> tuple[FloatArray, FloatArray]:
    """A Motive pose in the project's frame. up='y' (Motive's default): ENU x = Motive x,
    y = -Motive z, z = Motive y, a proper rotation C; the body-to-world rotation R becomes
    C R C^T, whose quaternion is (C v, w). up='z': Motive's Z-up streaming is ENU already."""
    p = np.asarray(position_m, dtype=float)
    q = np.asarray(quaternion_xyzw, dtype=float)
    if up == "z":
        return p.copy(), q.copy()
    if up != "y":
        raise ValueError(f"Motive's up axis is 'y' or 'z', not {up!r}")
    return (
        np.array([p[0], -p[2], p[1]]),
        np.array([q[0], -q[2], q[1], q[3]]),
    )


# --- encoding: the emulator's side and the client's requests ---------------------------------


def _packet(msg_id: int, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError(f"a NatNet payload is at most 65535 bytes, this one {len(payload)}")
    return _HDR.pack(msg_id, len(payload)) + payload


def _name(text: str) -> bytes:
    raw = text.encode("utf-8")[: NAME_FIELD - 1]
    return raw + b"\0" * (NAME_FIELD - len(raw))


def _ver(v: Version) -> bytes:
    return _VER.pack(v.major, v.minor, v.build, v.revision)


def encode_connect(
    name: str = "groundstation", app: Version | None = None, natnet: Version = V3_0
) -> bytes:
    """The client's CONNECT (NatNet 3.0 and later servers answer it with SERVERINFO)."""
    app = app or Version(1, 0)
    return _packet(MessageId.CONNECT, _name(name) + _ver(app) + _ver(natnet))


def encode_request(text: str) -> bytes:
    return _packet(MessageId.REQUEST, text.encode("utf-8") + b"\0")


def encode_simple(msg_id: MessageId) -> bytes:
    """A message without payload: REQUEST_MODELDEF, KEEPALIVE, DISCONNECT."""
    return _packet(msg_id, b"")


def encode_response(payload: bytes) -> bytes:
    return _packet(MessageId.RESPONSE, payload)


def encode_echo_request(stamp: int) -> bytes:
    return _packet(MessageId.ECHOREQUEST, _U64.pack(stamp))


def encode_echo_response(client_stamp: int, server_stamp: int) -> bytes:
    return _packet(MessageId.ECHORESPONSE, _U64.pack(client_stamp) + _U64.pack(server_stamp))


def encode_server_info(info: ServerInfo) -> bytes:
    payload = _name(info.app_name) + _ver(info.app_version) + _ver(info.natnet_version)
    if info.clock_hz is not None:
        a, b, c, d = (int(x) for x in (info.multicast_address or "0.0.0.0").split("."))
        payload += (
            _U64.pack(info.clock_hz)
            + struct.pack("<HB", info.data_port or 0, 1 if info.multicast else 0)
            + _VER.pack(a, b, c, d)
        )
    return _packet(MessageId.SERVERINFO, payload)


def _sized(v: Version, count: int, body: bytes) -> bytes:
    """A section: its count, (4.1 and later) its byte count, its items."""
    return _I32.pack(count) + (_I32.pack(len(body)) if v.at_least(4, 1) else b"") + body


def encode_modeldef(bodies: Sequence[RigidBodyDescription], v: Version) -> bytes:
    parts = []
    for rb in bodies:
        item = (
            rb.name.encode("utf-8")
            + b"\0"
            + struct.pack("<ii3f", rb.id, rb.parent_id, *rb.offset_m)
        )
        if v.major >= 3:
            n = len(rb.marker_positions_m)
            item += _I32.pack(n) + b"".join(_VEC3.pack(*m) for m in rb.marker_positions_m)
            item += b"".join(_I32.pack(0) for _ in range(n))
            if v.major >= 4:
                item += b"".join(f"Marker{i + 1}".encode() + b"\0" for i in range(n))
        parts.append(_I32.pack(1) + (_I32.pack(len(item)) if v.at_least(4, 1) else b"") + item)
    return _packet(MessageId.MODELDEF, _I32.pack(len(parts)) + b"".join(parts))


def encode_frame(frame: Frame, v: Version) -> bytes:
    """A FRAMEOFDATA in the layout of stream version v, with frame's rigid bodies (marker sets,
    markers, skeletons, assets, force plates and devices empty)."""
    out = [_I32.pack(frame.frame_number)]
    out.append(_sized(v, 0, b""))  # marker sets
    out.append(_sized(v, 0, b""))  # other markers
    body = b""
    for rb in frame.rigid_bodies:
        body += _RB.pack(rb.id, *rb.position_m, *rb.quaternion_xyzw)
        if v.major < 3:
            body += _I32.pack(0)
        err = rb.mean_error_m if rb.mean_error_m is not None else 0.0
        body += _F32.pack(err)
        if v.at_least(2, 6):
            body += _I16.pack(1 if rb.tracking_valid else 0)
    out.append(_sized(v, len(frame.rigid_bodies), body))
    if v.at_least(2, 1):
        out.append(_sized(v, 0, b""))  # skeletons
    if v.at_least(4, 1):
        out.append(_sized(v, 0, b""))  # assets
    if v.at_least(2, 3):
        out.append(_sized(v, 0, b""))  # labeled markers
    if v.at_least(2, 9):
        out.append(_sized(v, 0, b""))  # force plates
    if v.at_least(2, 11):
        out.append(_sized(v, 0, b""))  # devices
    if v.major < 3:
        out.append(_F32.pack(frame.latency_field or 0.0))
    out.append(_U32.pack(frame.timecode) + _U32.pack(frame.timecode_sub))
    ts = frame.timestamp_s or 0.0
    if v.at_least(2, 7):
        out.append(_F64.pack(ts))
    elif v.at_least(2, 6):
        out.append(_F32.pack(ts))
    if v.major >= 3:
        out.append(
            _U64.pack(frame.mid_exposure or 0)
            + _U64.pack(frame.data_received or 0)
            + _U64.pack(frame.transmit or 0)
        )
    if v.at_least(4, 1):
        sec, frac = frame.precision_timestamp or (0, 0)
        out.append(_U32.pack(sec) + _U32.pack(frac))
    if v.at_least(2, 6):
        out.append(_I16.pack(frame.params or 0))
    out.append(_I32.pack(0))
    return _packet(MessageId.FRAMEOFDATA, b"".join(out))
