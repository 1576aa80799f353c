"""MAVLink 2 framing with pymavlink's `MAVLink` object used as a pure encoder/decoder, message
signing, and the NED/FRD <-> ENU/FLU conversions (done here and nowhere else).

pymavlink arguments are always passed by keyword: a positional extra argument to `send()` is
taken as `force_mavlink1`.
"""

from __future__ import annotations

import hashlib
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav
from scipy.spatial.transform import Rotation

from drivers.errors import DriverError

FloatArray = np.ndarray
Message = Any  # a pymavlink MAVLink_message subclass
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z: signing timestamps count 10 us from here


class SigningKeyError(DriverError):
    """A signing key file that cannot be used; the message names the file."""


def load_key(path: str | Path) -> bytes:
    """The 32-byte secret in a key file: 64 hex digits, or else a passphrase whose SHA-256 is
    the key (as MAVProxy's `signing setup PASSPHRASE` makes it)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningKeyError(f"{p}: cannot read the signing key: {exc}") from None
    if not text:
        raise SigningKeyError(f"{p}: the signing key file is empty")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode()).digest()


class _Sink:
    def __init__(self) -> None:
        self.data = bytearray()

    def write(self, b: bytes) -> None:
        self.data += b


class MavCodec:
    """Encode and decode MAVLink 2 for one end of a link (our system and component ids).

    With a key, every outgoing message is signed and incoming messages that are unsigned or
    wrongly signed are rejected; rejections are counted in `dropped` by reason, as are bytes
    that are not MAVLink. Nothing here raises on bad input.
    """

    def __init__(
        self,
        system_id: int,
        component_id: int,
        *,
        key: bytes | None = None,
        link_id: int = 0,
        wall_time_s: float = 0.0,
    ) -> None:
        self._sink = _Sink()
        self.mav = mav.MAVLink(self._sink, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.dropped: Counter[str] = Counter()
        self.received = 0
        if key is not None:
            if len(key) != 32:
                raise SigningKeyError(f"a signing key has 32 bytes, got {len(key)}")
            s = self.mav.signing
            s.secret_key = key
            s.link_id = link_id
            s.sign_outgoing = True
            s.allow_unsigned_callback = None  # unsigned or wrongly signed: rejected
            self.set_time(wall_time_s)

    @property
    def signed(self) -> bool:
        return self.mav.signing.secret_key is not None

    def set_time(self, wall_time_s: float) -> None:
        """Keep the signing timestamp at least the wall clock (it must never go backwards)."""
        if self.signed:
            ts = int((wall_time_s - SIGNING_EPOCH_UNIX_S) * 100_000)
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, ts)

    def encode(self, msg: Message) -> bytes:
        self.mav.send(msg)
        out = bytes(self._sink.data)
        self._sink.data.clear()
        return out

    def decode(self, data: bytes, *, datagram: bool = False) -> list[Message]:
        """The messages in `data`. On a stream a message may be split across calls; a datagram
        holds whole messages, so what is left of one is dropped as truncated."""
        out: list[Message] = []
        if datagram:
            self._reset()
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises a few kinds on garbage; count, go on
            self.dropped[type(exc).__name__] += 1
            self._reset()
            return out
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                reason = str(getattr(m, "reason", "bad data"))
                key = "invalid signature" if "signature" in reason.lower() else reason.split(" ")[0]
                self.dropped[key] += 1
                continue
            self.received += 1
            out.append(m)
        if datagram and self.mav.buf_len() > 0:
            self.dropped["truncated"] += 1
            self._reset()
        return out

    def _reset(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mav.HEADER_LEN_V1 + 2


# -- frames ----------------------------------------------------------------------------------
_NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])
_R_ENU_NED = Rotation.from_matrix(_NED_TO_ENU)
_R_FRD_FLU = Rotation.from_matrix(_FRD_TO_FLU)


def ned_to_enu(v: FloatArray) -> FloatArray:
    """A vector (3,) from north-east-down to east-north-up (the same map both ways)."""
    return _NED_TO_ENU @ np.asarray(v, dtype=float)


enu_to_ned = ned_to_enu


def attitude_enu_flu(roll: float, pitch: float, yaw: float) -> Rotation:
    """MAVLink's roll, pitch, yaw (FRD body in NED) as the FLU-body-to-ENU rotation."""
    r_ned_frd = Rotation.from_euler("ZYX", [yaw, pitch, roll])
    return _R_ENU_NED * r_ned_frd * _R_FRD_FLU


def attitude_ned_frd(r_enu_flu: Rotation) -> tuple[float, float, float]:
    """The inverse: (roll, pitch, yaw) of the FRD body in NED."""
    r = _R_ENU_NED.inv() * r_enu_flu * _R_FRD_FLU.inv()
    yaw, pitch, roll = r.as_euler("ZYX")
    return float(roll), float(pitch), float(yaw)


def quaternion_wxyz_to_rotation_enu(q_wxyz: FloatArray) -> Rotation:
    """A MAVLink quaternion (w, x, y, z; FRD body to NED) as the FLU-to-ENU rotation."""
    w, x, y, z = (float(v) for v in q_wxyz)
    return _R_ENU_NED * Rotation.from_quat([x, y, z, w]) * _R_FRD_FLU


def rotation_enu_to_quaternion_wxyz(r_enu_flu: Rotation) -> list[float]:
    """The inverse: MAVLink's (w, x, y, z) of the FRD body in NED."""
    x, y, z, w = (_R_ENU_NED.inv() * r_enu_flu * _R_FRD_FLU.inv()).as_quat()
    return [float(w), float(x), float(y), float(z)]


def yaw_enu_from_ned(yaw_ned: float) -> float:
    """Heading clockwise from north -> yaw counter-clockwise from east."""
    return math.remainder(math.pi / 2 - yaw_ned, math.tau)


def yaw_ned_from_enu(yaw_enu: float) -> float:
    """Yaw counter-clockwise from east -> heading clockwise from north (the same map)."""
    return math.remainder(math.pi / 2 - yaw_enu, math.tau)


# ArduPilot's metres per 1e-7 degree of latitude (a sphere of 6,378,100 m): with it a point
# put on the map here comes back to the same local offset in the autopilot, to the millimetre
LATLON_TO_M = 0.011131884502145034


def enu_to_latlon_e7(
    east_m: float, north_m: float, origin_deg: tuple[float, float]
) -> tuple[int, int]:
    """A point of the local ENU frame (m from the vehicle's origin; ArduPilot's EKF origin, the
    home it boots at) as (latitude, longitude) in 1e-7 degrees: flat-earth offsets with the
    longitude scaled at the mid latitude, as ArduPilot offsets a location (good over the
    kilometres a fence spans)."""
    lat0 = round(origin_deg[0] * 1e7)
    lon0 = round(origin_deg[1] * 1e7)
    dlat = north_m / LATLON_TO_M
    scale = max(0.01, math.cos(math.radians((lat0 + dlat / 2) * 1e-7)))
    dlon = east_m / LATLON_TO_M / scale
    return round(lat0 + dlat), round(lon0 + dlon)


def latlon_e7_to_enu(
    lat_e7: int, lon_e7: int, origin_deg: tuple[float, float]
) -> tuple[float, float]:
    """The inverse: (east, north) m of a location from the origin."""
    lat0 = round(origin_deg[0] * 1e7)
    lon0 = round(origin_deg[1] * 1e7)
    scale = max(0.01, math.cos(math.radians((lat_e7 + lat0) / 2 * 1e-7)))
    return (lon_e7 - lon0) * LATLON_TO_M * scale, (lat_e7 - lat0) * LATLON_TO_M
