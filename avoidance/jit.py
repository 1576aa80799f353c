"""numba's cache made safe for closures: a name and a UUID for every kernel made per model.

numba names a cache file and a compiled symbol after a function's qualified name (the symbol
with a per-process counter), and keys a closure's cache entry on its captured values pickled.
Closures made by a factory share one qualified name, and a captured dispatcher pickles with a
UUID that is random per process: two models' closures then shared one cache file, and a process
that used both could run one model's machine code for the other. Every closure the core
compiles goes through compile_tagged: its qualified name carries a tag naming what it was made
for, and its UUID is stable (stable_uuids).
"""

from __future__ import annotations

import hashlib
import inspect
import os
import re
from typing import Any

from numba import njit

# Of fastmath's flags, only "arcp" (a division may become a multiplication by the reciprocal):
# it gives most of fastmath's speed here (30 us for an AR.Drone path against 27 us with every
# flag, 38 us with none) and, unlike "nnan" and "ninf", keeps a NaN or an inf what it is for
# the checks downstream (with those, LLVM may fold a comparison with a NaN away). One flag: the
# options are pickled into the cache key of every closure that calls a kernel, and a set of
# several strings pickles in an order that changes from process to process.
FASTMATH = {"arcp"}


def kernel_tag(f: Any) -> str:
    """A name for the dynamics kernel f that differs for every kernel: its module, its name and
    a hash of its code (the code of any function nested in it included).

    Every compiled closure made for f carries this tag in its qualified name. numba names a
    cache file and a compiled symbol after the qualified name (the symbol with a per-process
    counter): closures that shared one name for two models loaded, in a process that used
    both, the machine code of whichever model came first for the other.
    """
    py = getattr(f, "py_func", f)
    digest = hashlib.sha256()

    def feed(code: Any) -> None:
        digest.update(code.co_code)
        digest.update(repr(code.co_names).encode())
        for const in code.co_consts:
            if hasattr(const, "co_code"):
                feed(const)
            else:
                digest.update(repr(const).encode())

    feed(py.__code__)
    name = re.sub(r"\W", "_", f"{py.__module__}_{py.__qualname__}")
    return f"{name}_{digest.hexdigest()[:12]}"


def kernel_stamp(f: Any) -> str:
    """The source file of kernel f as numba stamps it (path, modification time, size): a
    kernel's code hash does not see the module globals it reads as constants, its file's stamp
    does. "nofile" for a kernel with no source file (numba cannot cache those anyway)."""
    py = getattr(f, "py_func", f)
    try:
        path = inspect.getfile(py)
        st = os.stat(path)
    except (OSError, TypeError):
        return "nofile"
    raw = f"{os.path.abspath(path)}:{st.st_mtime_ns}:{st.st_size}".encode()
    return hashlib.sha256(raw).hexdigest()[:12]


def compile_tagged(fn: Any, tag: str, stamp: str, *, fast: bool = False) -> Any:
    """njit(cache=True) for a closure made for one kernel: its qualified name gets the kernel's
    tag (the cache file and the compiled symbol are then the kernel's own), and its UUID, which
    numba pickles into the cache key of every closure that calls it, holds the tag and the
    kernel's source stamp (an edited kernel is compiled anew)."""
    fn.__qualname__ = f"{tag}.{fn.__name__}"
    d = njit(cache=True, fastmath=FASTMATH if fast else False)(fn)
    stable_uuids(stamp, d)
    return d


def stable_uuids(name: str, *dispatchers: Any) -> None:
    """Give each dispatcher a UUID made of name and its own qualified name, before first use.

    numba keys the cache of a closure on its captured values pickled, and a dispatcher pickles
    with its UUID, random per process unless set: every process then missed the cache of
    every closure here, compiled it again (seconds at start) and added one more entry to
    __pycache__. Set once: numba refuses a second UUID (a dispatcher that has one keeps it).
    `_set_uuid` is numba's own (private) setter; a numba without it only loses the cache of
    the closures, which tests/test_numba_cache.py then reports.
    """
    for d in dispatchers:
        setter = getattr(d, "_set_uuid", None)
        # (reading d._uuid would draw a random one: numba keeps the unset one here)
        if setter is not None and getattr(d, "_MemoMixin__uuid", None) is None:
            setter(f"avoidance:{name}:{d.py_func.__qualname__}")
