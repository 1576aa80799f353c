"""Campaigns on Ray: the same flights as the local engine, spread over a cluster.

`groundstation campaign ... --cluster auto` starts a local Ray instance (`ray.init()`) and
flies the campaign on its workers; `--cluster ray://HOST:PORT` connects to a running cluster
(Ray Client). Ray is an optional dependency (`pip install '.[cluster]'`); without it the
campaign stays on local processes.

The work is the local engine's: the same list of (world, filter, seed, ...) tuples, flown by
the same `campaign.fly_one`, in batches of `batch` runs a task (a task costs Ray about a
millisecond to schedule; a run costs tens of milliseconds). A batch whose worker dies is run
again (`max_retries`), and the results are put back in the order of the work, so the report is
the same, run for run, as the local engine's for the same seeds.
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Callable, Iterator, Sequence
from typing import Any

ENGINE_HELP = "auto (a local Ray instance) or ray://HOST:PORT (a running cluster)"
DEFAULT_BATCH = 16
MAX_RETRIES = 3


class ClusterError(RuntimeError):
    """Ray is missing, or the cluster cannot be reached."""


def _ray() -> Any:
    try:
        return importlib.import_module("ray")
    except ImportError:
        raise ClusterError(
            "--cluster needs Ray, which is not installed: pip install '.[cluster]' "
            "(or leave --cluster out to fly on local processes)"
        ) from None


def check_address(address: str) -> str:
    """The address as given, or ValueError naming the accepted forms."""
    if address == "auto" or (address.startswith("ray://") and len(address) > len("ray://")):
        return address
    raise ValueError(f"--cluster must be {ENGINE_HELP}, got {address!r}")


def connect(address: str, workers: int | None = None) -> Any:
    """ray, initialised for address ("auto": a local instance with `workers` CPUs, default
    all; "ray://HOST:PORT": that cluster)."""
    check_address(address)
    ray = _ray()
    if ray.is_initialized():
        return ray
    kwargs: dict[str, Any] = {
        "include_dashboard": False,
        "log_to_driver": False,
        "configure_logging": False,
    }
    if address == "auto":
        # a campaign's results are small: a small object store starts faster
        kwargs["object_store_memory"] = 256 * 1024 * 1024
    try:
        if address == "auto":
            ray.init(num_cpus=workers, **kwargs)
        else:
            ray.init(address=address, **kwargs)
    except Exception as exc:  # Ray raises ConnectionError, RuntimeError, ValueError, ...
        raise ClusterError(f"cannot start or reach Ray at {address!r}: {exc}") from exc
    return ray


def _fly_batch(fly: Callable[[tuple[Any, ...]], Any], work: Sequence[tuple[Any, ...]]) -> list[Any]:
    return [fly(a) for a in work]


def run_on_ray(
    address: str,
    fly: Callable[[tuple[Any, ...]], Any],
    work: Sequence[tuple[Any, ...]],
    *,
    workers: int | None = None,
    batch: int = DEFAULT_BATCH,
    progress: Callable[[int, int], None] | None = None,
) -> list[Any]:
    """fly(a) for every a in work on Ray, in the order of work; progress(done, total) as
    batches finish. A batch whose worker dies is retried up to MAX_RETRIES times; one that
    raises raises here."""
    ray = connect(address, workers)
    remote = ray.remote(max_retries=MAX_RETRIES, retry_exceptions=False)(_fly_batch)
    fly_ref = ray.put(fly)
    pending: dict[Any, int] = {}
    for start in range(0, len(work), batch):
        ref = remote.remote(fly_ref, list(work[start : start + batch]))
        pending[ref] = start
    results: list[Any] = [None] * len(work)
    done = 0
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            start = pending.pop(ref)
            out = ray.get(ref)
            results[start : start + len(out)] = out
            done += len(out)
            if progress:
                progress(done, len(work))
    return results


@contextlib.contextmanager
def session(address: str, workers: int | None = None) -> Iterator[Any]:
    """Ray connected for the duration (see connect); a Ray this started is shut down at the
    end, one already running is left as it was."""
    ray = _ray()
    started = not ray.is_initialized()
    connect(address, workers)
    try:
        yield ray
    finally:
        if started and ray.is_initialized():
            ray.shutdown()
