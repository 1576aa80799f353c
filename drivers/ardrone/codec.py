"""AR.Drone 2.0 wire formats: AT commands (UDP 5556) and navdata (UDP 5554). Pure: bytes in,
bytes out.

AT commands follow the SDK's format strings (ARDroneLib `Soft/Common/at_msgs.h`):
`AT*REF=%d,%d\\r`, `AT*PCMD=%d,%d,%d,%d,%d,%d\\r`, `AT*FTRIM=%d\\r`, `AT*CONFIG=%d,"%s","%s"\\r`,
`AT*CONFIG_IDS=%d,"%s","%s","%s"\\r`, `AT*COMWDG=%d\\r`, `AT*CTRL=%d,%d,%d\\r`. Each ends with CR;
several share one datagram of at most 1024 bytes. Floats travel as the signed 32-bit integer
with the same bits as the IEEE-754 single (-0.8 -> -1085485875; -0.0 is written 0).

Navdata (little-endian): uint32 header 0x55667788, uint32 state, uint32 sequence, uint32
vision flag, then options {uint16 tag, uint16 size counting its 4-byte header, payload}, the
last one tag 0xFFFF, size 8, holding the uint32 sum of every byte before it. Options are
skipped by their declared size; only the demo option (tag 0, 148 bytes) is decoded here.
A packet that breaks a rule raises NavdataError with the reason; nothing else escapes.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

from drivers.errors import DriverError

AT_PORT = 5556
NAVDATA_PORT = 5554
MAX_DATAGRAM = 1024
NAVDATA_HEADER = 0x55667788
CHECKSUM_TAG = 0xFFFF
DEMO_TAG = 0
TIME_TAG = 1
DEMO_SIZE = 148
NAVDATA_WAKEUP = b"\x01\x00\x00\x00"

REF_BASE = 0x11540000  # bits 18, 20, 22, 24 and 28: always set by the SDK
REF_TAKEOFF = 1 << 9
REF_EMERGENCY = 1 << 8
PCMD_PROGRESSIVE = 1 << 0  # use the values; 0 means hover
CTRL_ACK = 5  # ACK_CONTROL_MODE: clear the config acknowledgement bit


class AtError(DriverError, ValueError):
    """An AT command that cannot be encoded, or an AT datagram that cannot be parsed."""


class NavdataError(DriverError, ValueError):
    """A navdata packet that breaks the format; the message is the reason."""


class State(enum.IntFlag):
    """Navdata state bits (ARDroneLib `config.h`, `def_ardrone_state_mask_t`)."""

    FLYING = 1 << 0
    VIDEO = 1 << 1
    VISION = 1 << 2
    CONTROL_ALGO = 1 << 3
    ALTITUDE_CONTROL = 1 << 4
    USER_FEEDBACK = 1 << 5
    COMMAND_ACK = 1 << 6
    CAMERA_READY = 1 << 7
    TRAVELLING = 1 << 8
    USB = 1 << 9
    NAVDATA_DEMO = 1 << 10
    NAVDATA_BOOTSTRAP = 1 << 11
    MOTOR_PROBLEM = 1 << 12
    COM_LOST = 1 << 13
    SOFTWARE_FAULT = 1 << 14
    BATTERY_LOW = 1 << 15
    USER_EMERGENCY = 1 << 16
    TIMER_ELAPSED = 1 << 17
    MAGNETO_CALIB = 1 << 18
    ANGLES_OUT_OF_RANGE = 1 << 19
    WIND = 1 << 20
    ULTRASOUND = 1 << 21
    CUTOUT = 1 << 22
    PIC_VERSION = 1 << 23
    ATCODEC_THREAD_ON = 1 << 24
    NAVDATA_THREAD_ON = 1 << 25
    VIDEO_THREAD_ON = 1 << 26
    ACQ_THREAD_ON = 1 << 27
    CTRL_WATCHDOG = 1 << 28
    ADC_WATCHDOG = 1 << 29
    COM_WATCHDOG = 1 << 30
    EMERGENCY = 1 << 31


class CtrlState(enum.IntEnum):
    """The major control state, ctrl_state >> 16 (ARDroneLib `control_states.h`)."""

    DEFAULT = 0
    INIT = 1
    LANDED = 2
    FLYING = 3
    HOVERING = 4
    TEST = 5
    TAKING_OFF = 6
    GOTO_FIX = 7
    LANDING = 8
    LOOPING = 9


# -- AT commands -------------------------------------------------------------------------------
def float_bits(x: float) -> int:
    """The signed 32-bit integer with the bits of x as an IEEE-754 single; -0.0 -> 0."""
    if not math.isfinite(x):
        raise AtError(f"AT float argument is not finite: {x}")
    if x == 0.0:
        return 0
    return int(struct.unpack("<i", struct.pack("<f", x))[0])


def bits_float(i: int) -> float:
    """The inverse of float_bits."""
    return float(struct.unpack("<f", struct.pack("<i", i))[0])


def _seq(seq: int) -> str:
    if not 1 <= seq <= 0xFFFFFFFF:
        raise AtError(f"AT sequence number out of range: {seq}")
    return str(seq)


def _quoted(s: str) -> str:
    if '"' in s or "\r" in s or "\n" in s:
        raise AtError(f"AT string argument may not hold quotes or line ends: {s!r}")
    return f'"{s}"'


def at_ref(seq: int, *, takeoff: bool = False, emergency: bool = False) -> bytes:
    """AT*REF: bit 9 set = take off / stay flying, clear = land; bit 8 = emergency toggle."""
    value = REF_BASE | (REF_TAKEOFF if takeoff else 0) | (REF_EMERGENCY if emergency else 0)
    return f"AT*REF={_seq(seq)},{value}\r".encode()


def at_pcmd(
    seq: int, roll: float, pitch: float, gaz: float, yaw: float, *, progressive: bool = True
) -> bytes:
    """AT*PCMD with values in [-1, 1]: roll < 0 banks left, pitch < 0 noses down (forward),
    gaz < 0 descends, yaw < 0 turns counter-clockwise. progressive=False is hover."""
    for name, v in (("roll", roll), ("pitch", pitch), ("gaz", gaz), ("yaw", yaw)):
        if not (math.isfinite(v) and -1.0 <= v <= 1.0):
            raise AtError(f"AT*PCMD {name} must be a number in [-1, 1], got {v}")
    flag = PCMD_PROGRESSIVE if progressive else 0
    args = ",".join(str(float_bits(v)) for v in (roll, pitch, gaz, yaw))
    return f"AT*PCMD={_seq(seq)},{flag},{args}\r".encode()


def at_hover(seq: int) -> bytes:
    """AT*PCMD with the progressive flag clear: hold position."""
    return f"AT*PCMD={_seq(seq)},0,0,0,0,0\r".encode()


def at_ftrim(seq: int) -> bytes:
    """AT*FTRIM: flat trim, on the ground only."""
    return f"AT*FTRIM={_seq(seq)}\r".encode()


def at_config(seq: int, key: str, value: str) -> bytes:
    return f"AT*CONFIG={_seq(seq)},{_quoted(key)},{_quoted(value)}\r".encode()


def at_config_ids(seq: int, session: str, profile: str, application: str) -> bytes:
    return (
        f"AT*CONFIG_IDS={_seq(seq)},{_quoted(session)},{_quoted(profile)},{_quoted(application)}\r"
    ).encode()


def at_comwdg(seq: int) -> bytes:
    """AT*COMWDG: reset the communication watchdog."""
    return f"AT*COMWDG={_seq(seq)}\r".encode()


def at_ctrl(seq: int, mode: int, arg: int = 0) -> bytes:
    return f"AT*CTRL={_seq(seq)},{mode},{arg}\r".encode()


def pack_datagrams(commands: list[bytes]) -> list[bytes]:
    """Commands joined into as few datagrams of at most 1024 bytes as their order allows."""
    out: list[bytes] = []
    current = b""
    for c in commands:
        if len(c) > MAX_DATAGRAM:
            raise AtError(f"AT command longer than {MAX_DATAGRAM} bytes: {c[:40]!r}...")
        if len(current) + len(c) > MAX_DATAGRAM:
            out.append(current)
            current = b""
        current += c
    if current:
        out.append(current)
    return out


@dataclass(frozen=True)
class AtCommand:
    """One parsed AT command: its name (REF, PCMD, ...), sequence number and the arguments
    after it, strings unquoted."""

    name: str
    seq: int
    args: tuple[str, ...]

    def ints(self, n: int) -> tuple[int, ...]:
        """The first n arguments as integers; AtError when there are fewer or one is not."""
        if len(self.args) < n:
            raise AtError(f"AT*{self.name} needs {n} arguments, got {len(self.args)}")
        try:
            return tuple(int(a) for a in self.args[:n])
        except ValueError as exc:
            raise AtError(f"AT*{self.name}: {exc}") from None


def _split_args(text: str) -> list[str]:
    args: list[str] = []
    current = ""
    quoted = False
    was_quoted = False
    for ch in text:
        if ch == '"':
            quoted = not quoted
            was_quoted = True
        elif ch == "," and not quoted:
            args.append(current)
            current, was_quoted = "", False
        else:
            current += ch
    if quoted:
        raise AtError(f"unterminated string in AT arguments: {text!r}")
    if current or was_quoted or args:
        args.append(current)
    return args


def parse_at(data: bytes) -> tuple[list[AtCommand], list[str]]:
    """The commands in one AT datagram, and the reason for each piece that is not one (a
    drone drops what it cannot parse and keeps the rest)."""
    commands: list[AtCommand] = []
    errors: list[str] = []
    if len(data) > MAX_DATAGRAM:
        return commands, [f"datagram of {len(data)} bytes is over {MAX_DATAGRAM}"]
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        return commands, ["datagram is not ASCII"]
    pieces = text.split("\r")
    if pieces[-1]:
        errors.append(f"command not ended by CR: {pieces[-1][:40]!r}")
    for piece in pieces[:-1]:
        if "\n" in piece:
            errors.append(f"LF inside a command (the terminator is CR): {piece[:40]!r}")
            continue
        if not piece.startswith("AT*") or "=" not in piece:
            errors.append(f"not an AT command: {piece[:40]!r}")
            continue
        name, _, rest = piece[3:].partition("=")
        try:
            fields = _split_args(rest)
            seq = int(fields[0])
        except (AtError, ValueError, IndexError):
            errors.append(f"AT*{name}: bad sequence number or arguments: {rest[:40]!r}")
            continue
        commands.append(AtCommand(name, seq, tuple(fields[1:])))
    return commands, errors


# -- navdata -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Demo:
    """The navdata_demo option (tag 0). ctrl_state: major << 16 | minor; battery_pct;
    theta (pitch), phi (roll), psi (yaw) in millidegrees as the drone reports them (its own
    front-right-down conventions: nose up, right wing down, clockwise are positive);
    altitude_mm; vx, vy, vz in mm/s along the drone's forward, right, down axes."""

    ctrl_state: int
    battery_pct: int
    theta_mdeg: float
    phi_mdeg: float
    psi_mdeg: float
    altitude_mm: int
    vx_mm_s: float
    vy_mm_s: float
    vz_mm_s: float
    num_frames: int = 0

    @property
    def major(self) -> int:
        return self.ctrl_state >> 16

    @property
    def minor(self) -> int:
        return self.ctrl_state & 0xFFFF


_DEMO = struct.Struct("<IIfffifffI")  # the first 40 bytes of the 144-byte payload


@dataclass(frozen=True)
class Option:
    tag: int
    offset: int  # of its 4-byte header in the packet
    payload: bytes


@dataclass(frozen=True)
class Navdata:
    """One decoded packet: state bits, sequence number, vision flag, every option by tag and
    offset, the demo option when present, and the (valid) checksum."""

    state: State
    sequence: int
    vision_flag: int
    options: tuple[Option, ...]
    demo: Demo | None
    checksum: int

    def option(self, tag: int) -> Option | None:
        return next((o for o in self.options if o.tag == tag), None)


def decode_navdata(data: bytes) -> Navdata:
    """The packet decoded, or NavdataError with the reason it was rejected."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise NavdataError(f"navdata must be bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) < 16 + 8:
        raise NavdataError(f"packet of {len(data)} bytes is shorter than header and checksum")
    header, state, sequence, vision = struct.unpack_from("<IIII", data, 0)
    if header != NAVDATA_HEADER:
        raise NavdataError(f"bad header 0x{header:08x} (expected 0x{NAVDATA_HEADER:08x})")
    options: list[Option] = []
    offset = 16
    demo: Demo | None = None
    while True:
        if offset + 4 > len(data):
            raise NavdataError(f"no checksum option: packet ends at byte {len(data)}")
        tag, size = struct.unpack_from("<HH", data, offset)
        if size < 4:
            raise NavdataError(f"option {tag} at byte {offset} declares size {size} < 4")
        if offset + size > len(data):
            raise NavdataError(
                f"option {tag} at byte {offset} of size {size} reaches beyond the packet "
                f"({len(data)} bytes)"
            )
        payload = data[offset + 4 : offset + size]
        if tag == CHECKSUM_TAG:
            if size != 8:
                raise NavdataError(f"checksum option of size {size} (expected 8)")
            (field,) = struct.unpack_from("<I", payload, 0)
            computed = sum(data[:offset]) & 0xFFFFFFFF
            if field != computed:
                raise NavdataError(f"bad checksum: packet says {field}, bytes sum to {computed}")
            return Navdata(State(state), sequence, vision, tuple(options), demo, field)
        if tag == DEMO_TAG:
            if size != DEMO_SIZE:
                raise NavdataError(f"demo option of size {size} (expected {DEMO_SIZE})")
            demo = Demo(*_DEMO.unpack_from(payload, 0))
        options.append(Option(tag, offset, payload))
        offset += size


def encode_navdata(
    state: int,
    sequence: int,
    vision_flag: int = 0,
    demo: Demo | None = None,
    options: tuple[tuple[int, bytes], ...] = (),
) -> bytes:
    """A navdata packet: the demo option first when given, then `options` (tag, payload), then
    the checksum; what the emulator sends."""
    body = struct.pack(
        "<IIII", NAVDATA_HEADER, state & 0xFFFFFFFF, sequence & 0xFFFFFFFF, vision_flag
    )
    parts = []
    if demo is not None:
        payload = _DEMO.pack(
            demo.ctrl_state,
            demo.battery_pct,
            demo.theta_mdeg,
            demo.phi_mdeg,
            demo.psi_mdeg,
            demo.altitude_mm,
            demo.vx_mm_s,
            demo.vy_mm_s,
            demo.vz_mm_s,
            demo.num_frames,
        )
        parts.append((DEMO_TAG, payload + bytes(DEMO_SIZE - 4 - len(payload))))
    parts.extend(options)
    for tag, payload in parts:
        if len(payload) + 4 > 0xFFFF:
            raise NavdataError(f"option {tag} of {len(payload)} bytes is too long")
        body += struct.pack("<HH", tag, len(payload) + 4) + payload
    return body + struct.pack("<HHI", CHECKSUM_TAG, 8, sum(body) & 0xFFFFFFFF)


def time_option(t_s: float) -> bytes:
    """The time option's payload: seconds in the top 11 bits, microseconds in the low 21."""
    seconds = int(t_s) & 0x7FF
    micros = round((t_s - int(t_s)) * 1e6) & 0x1FFFFF
    return struct.pack("<I", seconds << 21 | micros)
