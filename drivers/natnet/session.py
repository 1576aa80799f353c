"""A NatNet client's logic without sockets: what to send when, and poses out of frames.

URI: ``natnet://SERVER[?body=NAME|ID&local=ADDR&multicast=GROUP|off&command_port=1510&
data_port=1511&up=y|z&version=X.Y]``

- SERVER: Motive's address (its command port answers CONNECT with SERVERINFO).
- body: the rigid body to follow, by its id or its name in Motive (a name is looked up in
  the model definitions, requested from the server). Without it, a frame's only rigid body;
  a frame with several is counted `ambiguous_body` until one is named.
- multicast: the group the frames come on (default: the one SERVERINFO names, Motive's
  239.255.42.99); `off` for unicast, where the frames come to the client's command socket,
  which keeps itself known to the server with a KEEPALIVE a second.
- local: the interface address to join the group on and bind to (default: any).
- data_port: where multicast frames come (default: the one SERVERINFO names, 1511).
- up: Motive's up axis, `y` (its default) or `z` (Motive's streaming "Up Axis" set to Z):
  NatNet does not carry it, so it is said here. Poses come out in ENU either way.
- version: the stream's NatNet version, for a server that does not answer CONNECT (frames
  are only decoded once the version is known, from SERVERINFO or from here).

Pure: `now` is passed in; the adapter (drivers.natnet.client) owns the sockets and the clock.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from drivers.errors import UriError
from drivers.natnet import codec
from drivers.natnet.codec import MessageId, NatNetDecodeError, Version
from drivers.types import PoseSample
from drivers.uri import Query

COMMAND_PORT = 1510
DATA_PORT = 1511
MULTICAST_GROUP = "239.255.42.99"
CONNECT_EVERY_S = 1.0
KEEPALIVE_EVERY_S = 1.0
MODELDEF_EVERY_S = 1.0


@dataclass(frozen=True)
class NatNetAddress:
    server: str
    body: str | int | None = None
    local: str | None = None
    multicast: str | None = None  # None: what SERVERINFO says; "off": unicast
    command_port: int = COMMAND_PORT
    data_port: int | None = None  # None: what SERVERINFO says
    up: str = "y"
    version: Version | None = None

    @property
    def unicast(self) -> bool:
        return self.multicast == "off"


def parse_uri(uri: str) -> NatNetAddress:
    q = Query(
        uri, "natnet", {"body", "local", "multicast", "command_port", "data_port", "up", "version"}
    )
    host = q.parts.hostname
    if not host:
        raise UriError(f"{uri}: no server (try natnet://192.168.1.10?body=1)")
    body_text = q.text("body")
    body: str | int | None = None
    if body_text is not None:
        if not body_text:
            raise UriError(f"{uri}: body is empty: give a rigid body's id or name")
        body = int(body_text) if body_text.lstrip("-").isdigit() else body_text
    multicast = q.text("multicast")
    if multicast is not None and multicast.lower() != "off":
        multicast = q.address("multicast", None)
        if multicast is not None and not _is_multicast(multicast):
            raise UriError(f"{uri}: multicast {multicast} is not a multicast group (224-239.x)")
    elif multicast is not None:
        multicast = "off"
    version = None
    if q.text("version") is not None:
        try:
            version = Version.parse(q.text("version") or "")
        except ValueError as exc:
            raise UriError(f"{uri}: {exc}") from None
        if not codec.SUPPORTED_MIN <= version <= codec.SUPPORTED_MAX:
            raise UriError(f"{uri}: NatNet {version} is not one of 2.5 to 4.1")
    data_port = q.port("data_port", -1)
    return NatNetAddress(
        server=host,
        body=body,
        local=q.address("local", None),
        multicast=multicast,
        command_port=q.port("command_port", COMMAND_PORT),
        data_port=None if data_port < 0 else data_port,
        up=q.choice("up", "y", ("y", "z")),
        version=version,
    )


def _is_multicast(addr: str) -> bool:
    first = int(addr.split(".")[0]) if "." in addr else 0
    return 224 <= first <= 239


class NatNetSession:
    """What a client says to the server and what it makes of the replies.

    `due(now)` gives the command-channel packets to send now (CONNECT until SERVERINFO
    arrives, the model definitions when a body is named by name or the server says its
    models changed, KEEPALIVE in unicast). `on_packet(data, now)` takes any datagram from the
    server and returns a PoseSample when it was a frame with the body tracked. Every packet
    that gives no pose is counted in `counts` by why."""

    def __init__(self, address: NatNetAddress) -> None:
        self.address = address
        self.counts: Counter[str] = Counter()
        self.server: codec.ServerInfo | None = None
        self.version: Version | None = address.version
        self.models: codec.ModelDef | None = None
        self.frame_rate_hz: float | None = None
        self.body_id: int | None = address.body if isinstance(address.body, int) else None
        self.last_frame: int | None = None
        self.last_latency_s: float | None = None
        self.bodies_seen: tuple[int, ...] = ()
        self._next_connect = -math.inf
        self._next_keepalive = -math.inf
        self._next_modeldef = -math.inf
        self._want_models = isinstance(address.body, str)
        self._asked_frame_rate = False

    # -- what to send ------------------------------------------------------------------------

    def due(self, now: float) -> list[bytes]:
        out: list[bytes] = []
        if self.server is None and now >= self._next_connect:
            out.append(codec.encode_connect())
            self._next_connect = now + CONNECT_EVERY_S
        if self.server is not None and not self._asked_frame_rate:
            out.append(codec.encode_request("FrameRate"))
            self._asked_frame_rate = True
        if self._want_models and self.version is not None and now >= self._next_modeldef:
            out.append(codec.encode_simple(MessageId.REQUEST_MODELDEF))
            self._next_modeldef = now + MODELDEF_EVERY_S
        if self.address.unicast and now >= self._next_keepalive:
            out.append(codec.encode_simple(MessageId.KEEPALIVE))
            self._next_keepalive = now + KEEPALIVE_EVERY_S
        return out

    @property
    def multicast_group(self) -> str | None:
        """Where frames come: the URI's group, else SERVERINFO's; None for unicast (or while
        the server has not said)."""
        if self.address.unicast:
            return None
        if self.address.multicast is not None:
            return self.address.multicast
        if self.server is not None and self.server.multicast:
            return self.server.multicast_address
        if self.server is not None and self.server.clock_hz is None:
            return MULTICAST_GROUP  # NatNet 2.x says nothing about its connection
        return None

    @property
    def data_port(self) -> int:
        if self.address.data_port is not None:
            return self.address.data_port
        if self.server is not None and self.server.data_port:
            return self.server.data_port
        return DATA_PORT

    # -- what came ---------------------------------------------------------------------------

    def on_packet(self, data: bytes, now: float) -> PoseSample | None:
        self.counts["packets"] += 1
        try:
            msg_id, _ = codec.header(data)
            if msg_id == MessageId.FRAMEOFDATA and self.version is None:
                self.counts["before_server_info"] += 1
                return None
            msg = codec.decode(data, self.version)
        except NatNetDecodeError as exc:
            self.counts[f"bad_{exc.reason}"] += 1
            return None
        if isinstance(msg, codec.Frame):
            return self._frame(msg, now)
        if isinstance(msg, codec.ServerInfo):
            self._server_info(msg)
        elif isinstance(msg, codec.ModelDef):
            self.models = msg
            self._want_models = False
            if isinstance(self.address.body, str):
                self.body_id = msg.body_id(self.address.body)
                if self.body_id is None:
                    self.counts["body_not_in_models"] += 1
        elif isinstance(msg, codec.Response):
            rate = msg.as_float
            if rate is not None and math.isfinite(rate) and 0 < rate < 10000:
                self.frame_rate_hz = rate
        elif isinstance(msg, codec.Other) and msg.message_id == MessageId.UNRECOGNIZED_REQUEST:
            self.counts["unrecognized_request"] += 1
        return None

    def _server_info(self, info: codec.ServerInfo) -> None:
        first = self.server is None
        self.server = info
        if self.address.version is None:
            v = info.natnet_version
            if not codec.SUPPORTED_MIN <= v <= codec.SUPPORTED_MAX:
                self.counts["unsupported_version"] += 1
                self.version = None
                return
            self.version = v
        if first and isinstance(self.address.body, str):
            self._want_models = True

    def _frame(self, frame: codec.Frame, now: float) -> PoseSample | None:
        if self.last_frame is not None and frame.frame_number <= self.last_frame:
            # NatNet frames count up; an older or repeated one (a duplicate datagram, a
            # reordering network) would move the pose back in time
            if self.last_frame - frame.frame_number < 1_000_000:
                self.counts["old_frame"] += 1
                return None
        self.last_frame = frame.frame_number
        if frame.models_changed and self.version is not None:
            self._want_models = True
            self._next_modeldef = -math.inf
        self.bodies_seen = tuple(rb.id for rb in frame.rigid_bodies)
        body = self._choose(frame)
        if body is None:
            return None
        if body.tracking_valid is False:
            self.counts["not_tracked"] += 1
            return None
        p, q = codec.motive_to_enu(body.position_m, body.quaternion_xyzw, self.address.up)
        if not (np.isfinite(p).all() and np.isfinite(q).all()):
            self.counts["nonfinite"] += 1
            return None
        norm = float(np.linalg.norm(q))
        if not 0.5 < norm < 1.5:
            self.counts["bad_quaternion"] += 1
            return None
        latency = frame.system_latency_s(self.server.clock_hz if self.server else None)
        if latency is not None and not 0.0 <= latency < 1.0:
            self.counts["bad_latency"] += 1
            latency = None
        self.last_latency_s = latency
        return PoseSample(
            t_s=now,
            capture_t_s=now - (latency or 0.0),
            position_m=p,
            attitude_xyzw=q / norm,
            source="natnet",
            seq=frame.frame_number,
            latency_s=latency,
        )

    def _choose(self, frame: codec.Frame) -> codec.RigidBody | None:
        if self.body_id is not None:
            body = frame.body(self.body_id)
            if body is None:
                self.counts["body_absent"] += 1
            return body
        if isinstance(self.address.body, str):
            self.counts["body_not_in_models" if self.models else "awaiting_models"] += 1
            return None
        if len(frame.rigid_bodies) == 1:
            return frame.rigid_bodies[0]
        self.counts["ambiguous_body" if frame.rigid_bodies else "body_absent"] += 1
        return None

    def status(self) -> dict[str, object]:
        s = self.server
        return {
            "server": None
            if s is None
            else {
                "app": f"{s.app_name} {s.app_version}",
                "natnet": str(s.natnet_version),
                "clock_hz": s.clock_hz,
                "multicast": s.multicast_address if s.multicast else None,
                "data_port": s.data_port,
            },
            "version": None if self.version is None else str(self.version),
            "frame_rate_hz": self.frame_rate_hz,
            "body": self.address.body,
            "body_id": self.body_id,
            "bodies_seen": list(self.bodies_seen),
            "models": None
            if self.models is None
            else {rb.name: rb.id for rb in self.models.rigid_bodies},
            "last_frame": self.last_frame,
            "latency_s": self.last_latency_s,
            "up": self.address.up,
        }
