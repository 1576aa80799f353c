"""An asyncio event loop whose clock is simulated: it jumps to the next timer whenever
nothing is ready, so a flight of simulated vehicles (`sim://`) runs as fast as the machine
computes it, with every `asyncio.sleep` and `loop.time()` exactly as in real time.

Sockets still work (their readiness is polled without waiting), but nothing outside the
process waits for simulated time: use it only where every participant is in the loop (the
`sim://` driver, scripted operators). `run(coro)` runs one coroutine in such a loop;
`tests/test_one_simulator.py` flies the campaign's closed loop and `sim://` through the
assisted-flight loop side by side with it.
"""

from __future__ import annotations

import asyncio
import selectors
from collections.abc import Coroutine
from typing import Any, TypeVar

T = TypeVar("T")


class _JumpingSelector(selectors.DefaultSelector):
    """A selector that never blocks: when nothing is ready it moves its loop's clock on by
    the time the loop would have waited (to its next timer)."""

    def __init__(self) -> None:
        super().__init__()
        self.now = 0.0

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        ready = super().select(0)
        if not ready:
            if timeout is None:
                raise RuntimeError(
                    "virtual time: nothing is scheduled and nothing is ready (the flight "
                    "waits for something outside the loop)"
                )
            self.now += max(0.0, timeout)
        return ready


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """A selector event loop with a simulated clock starting at 0 s (see the module)."""

    def __init__(self) -> None:
        self._jumping = _JumpingSelector()
        super().__init__(self._jumping)

    def time(self) -> float:
        return self._jumping.now


def run(coro: Coroutine[Any, Any, T]) -> T:
    """Run coro to completion in a new VirtualTimeLoop, and close it."""
    loop = VirtualTimeLoop()
    try:
        return loop.run_until_complete(coro)
    finally:
        loop.close()
