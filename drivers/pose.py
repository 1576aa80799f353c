"""The contract every pose source keeps (mocap, a UDP stream, zenoh, the vehicle's own).

A source is opened, then delivers `PoseSample`s: `latest` is the newest, `next_pose()` waits
for the next one. Nothing it receives raises into the caller's loop: a packet it cannot use
is counted in `counts` under the reason it was dropped, and `status()` says what the source
knows (the server, the body, what it dropped) in a form the CLI prints. Samples are in the
project's frame (ENU, quaternions [x, y, z, w]): each source converts at its edge.
"""

from __future__ import annotations

import asyncio
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable
from types import TracebackType
from typing import Self

from drivers.errors import LinkLost
from drivers.types import PoseSample


class PoseSource(ABC):
    """A stream of poses. Subclasses implement open, close and status, and hand every sample
    to `_deliver`."""

    scheme: str = ""

    def __init__(self, uri: str) -> None:
        self.uri = uri
        self.counts: Counter[str] = Counter()
        self._latest: PoseSample | None = None
        self._changed = asyncio.Event()
        # called with every sample as it is delivered (an estimator fusing each one)
        self.listeners: list[Callable[[PoseSample], None]] = []

    @property
    def latest(self) -> PoseSample | None:
        """The newest sample, None before the first."""
        return self._latest

    def _deliver(self, sample: PoseSample) -> None:
        self._latest = sample
        self.counts["poses"] += 1
        self._changed.set()
        for listener in self.listeners:
            listener(sample)

    def rehearse(self) -> None:
        """Take the newest datagram through the decoding once more, with nothing kept: a
        warm-up just before a pose is expected (`fly --tick pose` calls it; a decode made
        after the loop idled for a pose interval was 9 times slower than one made warm on
        the 2-core machine). This default does nothing."""
        return None

    async def next_pose(self, timeout_s: float) -> PoseSample:
        """The next sample after this call; LinkLost naming the source and what it dropped
        after timeout_s."""
        self._changed.clear()
        try:
            async with asyncio.timeout(timeout_s):  # (not wait_for: see drivers.aio)
                await self._changed.wait()
        except TimeoutError:
            raise LinkLost(
                f"{self.uri}: no pose for {timeout_s:g} s ({self.describe_drops()})"
            ) from None
        assert self._latest is not None
        return self._latest

    def describe_drops(self) -> str:
        drops = {k: v for k, v in self.counts.items() if k not in ("poses", "packets")}
        got = f"{self.counts['packets']} packets, {self.counts['poses']} poses"
        if not drops:
            return got
        return got + ", dropped: " + ", ".join(f"{k} {v}" for k, v in sorted(drops.items()))

    @abstractmethod
    async def open(self) -> None:
        """Bind, connect, subscribe; DriverError (UriError, OSError's message) when it cannot."""

    @abstractmethod
    async def close(self) -> None:
        """Release every socket and task."""

    def status(self) -> dict[str, object]:
        """What the source knows, for a person: counts and whatever the protocol tells."""
        return {"uri": self.uri, "counts": dict(self.counts)}

    async def __aenter__(self) -> Self:
        await self.open()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()


class DatagramInbox(asyncio.DatagramProtocol):
    """Hands every datagram to a callback with its sender; errors are counted, not raised."""

    def __init__(self, on_datagram: object, counts: Counter[str]) -> None:
        self.on_datagram = on_datagram
        self.counts = counts

    def datagram_received(self, data: bytes, addr: tuple[str | int, ...]) -> None:
        self.on_datagram(data, addr)  # type: ignore[operator]

    def error_received(self, exc: Exception) -> None:
        self.counts[f"socket_error_{type(exc).__name__}"] += 1
