"""An asyncio event loop whose clock is simulated: it jumps to the next timer whenever
nothing is ready, so a flight of simulated vehicles (`sim://`) runs as fast as the machine
computes it, with every `asyncio.sleep` and `loop.time()` exactly as in real time.

- The clock jumps to the due time of the earliest timer itself (not to now plus the wait,
  which rounds): a `loop.call_at(t, ...)` runs with `loop.time() == t` exactly, so a control
  loop scheduled on `t0 + k * period` ticks at the same instants as the campaign's closed loop.
- Work handed to a thread (`asyncio.to_thread`, `run_in_executor`) runs at once, inline, in
  no simulated time: a warm-up that takes a real second must not let the simulated vehicle
  fly on meanwhile, by an amount that depends on this machine's speed.

Sockets still work (their readiness is polled without waiting), but nothing outside the
process waits for simulated time: use it only where every participant is in the loop (the
`sim://` driver, scripted operators). `run(coro)` runs one coroutine in such a loop;
`tests/test_one_simulator.py` flies the campaign's closed loop, the assisted-flight loop and
`groundstation fly`'s own loop (`groundstation.campaign.fly_flight(..., loop="fly")`) side by
side.
"""

from __future__ import annotations

import asyncio
import contextvars
import selectors
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

T = TypeVar("T")


def is_virtual(loop: asyncio.AbstractEventLoop | None = None) -> bool:
    """Whether the (running) loop's clock is simulated."""
    return isinstance(loop or asyncio.get_running_loop(), VirtualTimeLoop)


class _JumpingSelector(selectors.DefaultSelector):
    """A selector that never blocks: when nothing is ready it moves its loop's clock on to
    the loop's earliest timer (the time the loop would have waited for)."""

    def __init__(self) -> None:
        super().__init__()
        self.now = 0.0
        self.loop: VirtualTimeLoop | None = None

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        ready = super().select(0)
        if not ready:
            if timeout is None:
                raise RuntimeError(
                    "virtual time: nothing is scheduled and nothing is ready (the flight "
                    "waits for something outside the loop)"
                )
            if timeout > 0.0:  # (0: callbacks are ready, the clock stays)
                due = self.loop.next_due() if self.loop is not None else None
                self.now = due if due is not None and due > self.now else self.now + timeout
        return ready


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """A selector event loop with a simulated clock starting at 0 s (see the module)."""

    def __init__(self) -> None:
        self._jumping = _JumpingSelector()
        super().__init__(self._jumping)
        self._jumping.loop = self

    def time(self) -> float:
        return self._jumping.now

    def next_due(self) -> float | None:
        """The due time of the earliest timer: the head of asyncio's heap, which the loop
        clears of cancelled timers before it selects."""
        scheduled = self._scheduled  # type: ignore[attr-defined]
        return scheduled[0].when() if scheduled else None

    def run_in_executor(  # type: ignore[override]
        self, executor: Any, func: Callable[..., T], *args: Any
    ) -> asyncio.Future[T]:
        """Run func now, inline (see the module); its result or exception in a done future."""
        fut: asyncio.Future[T] = self.create_future()
        try:
            fut.set_result(contextvars.copy_context().run(func, *args))
        except BaseException as exc:  # handed to the awaiting task, as a thread's would be
            if isinstance(exc, KeyboardInterrupt | SystemExit):
                raise
            fut.set_exception(exc)
        return fut


def run(coro: Coroutine[Any, Any, T]) -> T:
    """Run coro to completion in a new VirtualTimeLoop, and close it."""
    loop = VirtualTimeLoop()
    try:
        return loop.run_until_complete(coro)
    finally:
        loop.close()
