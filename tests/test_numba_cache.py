"""numba's on-disk cache must hold across processes for the closures the models are built of.

numba keys a closure's cache entry on its captured values pickled; a captured kernel pickles
with its dispatcher's UUID, random per process unless avoidance sets it
(dynamics.stable_uuids). Without that, every process compiled the closures again (the compiled
filter loop takes seconds) and added one more entry to __pycache__. The check: the keys numba
would compute, in two fresh interpreters, are the same.
"""

from __future__ import annotations

import json
import subprocess
import sys

from tests.conftest import REPO

_KEYS = r"""
import hashlib, json
from numba.core.serialize import dumps
from avoidance import dynamics, models
kernels = [*dynamics.ARDRONE, *dynamics.VELOCITY,
           models.ArDroneModel._filter_loop, models.VelocityModel._filter_loop]
keys = {}
for d in kernels:
    cells = d.py_func.__closure__
    if cells:
        name = d._uuid
        keys[name] = hashlib.sha256(dumps(tuple(c.cell_contents for c in cells))).hexdigest()
print(json.dumps(keys))
"""


def _keys() -> dict[str, str]:
    proc = subprocess.run(
        [sys.executable, "-c", _KEYS], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    return dict(json.loads(proc.stdout))


def test_closure_cache_keys_are_the_same_in_every_process() -> None:
    first, second = _keys(), _keys()
    # the integrators of both models and both filter loops: 2 x 6 + 2 closures
    assert len(first) == 14
    assert first == second
