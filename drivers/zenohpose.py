"""Poses over eclipse-zenoh: ``zenoh://KEY_EXPR[?connect=ENDPOINT,...&listen=ENDPOINT,...&
interface=lo|auto|NAME&scouting=on|off]``.

The samples' payloads are the UDP pose stream's formats (drivers.udppose: the 80-byte
binary or a JSON line), with the same sequence rules. The session is a zenoh peer; by
default it finds its peers by zenoh's multicast scouting on the loopback interface only and
listens on a free TCP port of 127.0.0.1, so a pose from another process on this machine is
heard and nothing leaves it. To hear another machine: `interface=auto` (scouting on every
interface) or `connect=tcp/HOST:7447` (scouting then is not needed: `scouting=off`).

zenoh calls the subscriber from its own thread; each sample is handed to the event loop
with `call_soon_threadsafe` and handled there, so the pose source itself runs on the loop.
"""

from __future__ import annotations

import asyncio
import json
from dataclasses import dataclass
from typing import Any

from drivers.errors import DriverError, UriError
from drivers.pose import PoseSource
from drivers.udppose import PoseStream, WirePose, encode
from drivers.uri import Query


@dataclass(frozen=True)
class ZenohAddress:
    key: str
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    interface: str = "lo"
    scouting: bool = True


def _endpoints(uri: str, key: str, text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    eps = tuple(e for e in text.split(",") if e)
    for e in eps:
        proto, sep, rest = e.partition("/")
        if not sep or proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream") or not rest:
            raise UriError(f"{uri}: {key} endpoint {e!r} is not PROTO/ADDRESS (tcp/HOST:PORT)")
    return eps


def parse_uri(uri: str) -> ZenohAddress:
    q = Query(uri, "zenoh", {"connect", "listen", "interface", "scouting"})
    key = (q.parts.netloc + q.parts.path).strip("/")
    if not key:
        raise UriError(f"{uri}: no key expression (try zenoh://gs/drone1/pose)")
    if any(part == "" for part in key.split("/")):
        raise UriError(f"{uri}: key expression {key!r} has an empty chunk")
    connect = _endpoints(uri, "connect", q.text("connect")) or ()
    listen = _endpoints(uri, "listen", q.text("listen"))
    interface = q.text("interface", "lo") or "lo"
    scouting = q.choice("scouting", "on", ("on", "off")) == "on"
    return ZenohAddress(
        key,
        connect,
        listen if listen is not None else ZenohAddress.listen,
        interface,
        scouting,
    )


def zenoh_config(address: ZenohAddress) -> Any:
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps(list(address.listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(address.connect)))
    conf.insert_json5("scouting/multicast/enabled", "true" if address.scouting else "false")
    if address.interface != "auto":
        conf.insert_json5("scouting/multicast/interface", json.dumps(address.interface))
    return conf


def open_session(address: ZenohAddress, uri: str) -> Any:
    import zenoh

    try:
        return zenoh.open(zenoh_config(address))
    except Exception as exc:  # zenoh raises its own ZError for a bad endpoint or interface
        raise DriverError(f"{uri}: cannot open a zenoh session: {exc}") from None


class ZenohPoseSource(PoseSource):
    scheme = "zenoh"

    def __init__(self, uri: str) -> None:
        super().__init__(uri)
        self.address = parse_uri(uri)
        self.stream = PoseStream("zenoh")
        self.counts = self.stream.counts
        self._session: Any = None
        self._subscriber: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None

    async def open(self) -> None:
        self._loop = asyncio.get_running_loop()
        # opening a session binds sockets and starts zenoh's runtime: a few milliseconds,
        # done once before the loop flies, off the loop's thread
        self._session = await asyncio.to_thread(open_session, self.address, self.uri)
        self._subscriber = self._session.declare_subscriber(self.address.key, self._on_sample)

    def _on_sample(self, sample: Any) -> None:  # zenoh's thread
        data = bytes(sample.payload.to_bytes())
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._take, data)

    def _take(self, data: bytes) -> None:
        assert self._loop is not None
        sample = self.stream.take(data, self._loop.time())
        if sample is not None:
            self._deliver(sample)

    async def close(self) -> None:
        sub, session = self._subscriber, self._session
        self._subscriber = self._session = None
        if sub is not None:
            sub.undeclare()
        if session is not None:
            await asyncio.to_thread(session.close)

    def status(self) -> dict[str, object]:
        out = super().status()
        peers: list[str] = []
        if self._session is not None:
            peers = [str(z) for z in self._session.info.peers_zid()]
        out.update(
            {
                "key": self.address.key,
                "peers": peers,
                "connect": list(self.address.connect),
                "scouting": self.address.interface if self.address.scouting else "off",
                "last_seq": self.stream.last_seq,
            }
        )
        return out


class ZenohPosePublisher:
    """Puts poses on a key (the sending side, for the emulators and for tests)."""

    def __init__(self, uri: str) -> None:
        self.address = parse_uri(uri)
        self.uri = uri
        self._session: Any = None
        self._publisher: Any = None

    def open(self) -> None:
        self._session = open_session(self.address, self.uri)
        self._publisher = self._session.declare_publisher(self.address.key)

    def put(self, pose: WirePose | bytes) -> None:
        """A pose, or a payload already in one of the stream's formats."""
        assert self._publisher is not None, "open() first"
        self._publisher.put(pose if isinstance(pose, bytes) else encode(pose))

    def peers(self) -> int:
        return 0 if self._session is None else len(list(self._session.info.peers_zid()))

    def close(self) -> None:
        if self._publisher is not None:
            self._publisher.undeclare()
        if self._session is not None:
            self._session.close()
        self._publisher = self._session = None
