"""Small asyncio helpers the driver adapters share (the cores never use them)."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable

from drivers.errors import DriverError, LinkLost
from drivers.types import Telemetry


async def sleep_until(when: float) -> None:
    """Sleep until the running loop's clock reads `when`: a timer at that instant, not now
    plus a delay (which drifts by the rounding, and in simulated time makes each wake an
    instant of its own: groundstation.virtualtime)."""
    loop = asyncio.get_running_loop()
    if when <= loop.time():
        return
    fut: asyncio.Future[None] = loop.create_future()

    def wake() -> None:
        if not fut.done():
            fut.set_result(None)

    handle = loop.call_at(when, wake)
    try:
        await fut
    finally:
        handle.cancel()


async def stop_task(task: asyncio.Task[None] | None) -> None:
    """Cancel a background task and wait until it has finished."""
    if task is None:
        return
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task


async def wait_for_telemetry(
    changed: asyncio.Event,
    current: Callable[[], Telemetry | None],
    done: Callable[[Telemetry], bool],
    timeout_s: float,
    *,
    task: asyncio.Task[None] | None,
    lost: Callable[[], str],
) -> Telemetry:
    """The first telemetry for which done() holds, waking on `changed`; LinkLost with lost()'s
    message after timeout_s, DriverError at once when the adapter's background task died.
    current() returns None while the link is down."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while True:
        t = current()
        if t is not None and done(t):
            return t
        if task is not None and task.done() and not task.cancelled():
            exc = task.exception()
            raise DriverError(f"the link's background task stopped: {exc!r}") from exc
        changed.clear()
        left = deadline - loop.time()
        if left <= 0:
            raise LinkLost(lost())
        # asyncio.timeout, not wait_for: Python 3.11's wait_for loses a cancellation that
        # arrives as the event is set (the task then never ends)
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(min(left, 0.1)):
                await changed.wait()
