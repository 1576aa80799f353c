"""numba's on-disk cache gives every model its own machine code, in every process and order.

The closures made per model (dynamics integrators, fastloop's filter iteration) once shared a
qualified name: numba names a cache file and a compiled symbol after it, so a process that
loaded the AR.Drone's kernels and then the velocity vehicle's ran the AR.Drone's code for both
(NaN paths, a filter that answered "free" half a metre from a wall). The check is the way it
broke: processes that each fill one empty cache with one model, then processes that load
several models in both orders, each compared with a process that runs with the JIT off (no
compiled code, no cache at all). A model a user defines (a kernel in their own module) is one of
them, and editing its kernel must not bring back the old machine code.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import REPO, json_from_process, side_by_side

PROBE = REPO / "tests" / "cache_probe.py"

USER_MODEL = '''
import numpy as np
from numba import njit
from avoidance import RK4Model


@njit(cache=True)
def user_f(x, u, prm, dx):
    """A point mass flown by acceleration commands with linear drag."""
    for i in range(3):
        dx[i] = x[3 + i]
        dx[3 + i] = prm[0] * u[i] - DRAG * x[3 + i]


class UserModel(RK4Model):
    name = "user"
    state_names = ("px", "py", "pz", "vx", "vy", "vz")
    input_names = ("ax", "ay", "az")
    _kernel = staticmethod(user_f)

    def __init__(self):
        self._params = np.array([2.0])
        self.u_max = np.array([1.0, 1.0, 1.0])
        self.u_min = -self.u_max
'''


def _probe(
    models: list[str], cache: Path, user_dir: Path, *, jit: bool = True
) -> dict[str, dict[str, object]]:
    env = {} if jit else {"NUMBA_DISABLE_JIT": "1"}
    return dict(json_from_process([str(PROBE), *models], cache, path=[user_dir], env=env))


def _same(got: dict[str, object], want: dict[str, object], where: str) -> None:
    assert got["status"] == want["status"], (where, got, want)
    for key, value in want.items():
        if key == "status":
            continue
        a = np.asarray(got[key], dtype=float)
        b = np.asarray(value, dtype=float)
        # compiled code and the interpreter differ in the last bits only (arcp, FMA)
        assert np.all(np.isfinite(a)), (where, key, a)
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9, err_msg=f"{where}: {key}")


def _write_user_model(folder: Path, drag: float) -> None:
    (folder / "user_model.py").write_text(f"DRAG = {drag}\n" + USER_MODEL)
    # the kernel's own cache is invalidated by its file's time stamp; make it differ
    stamp = 1_700_000_000 + int(drag * 1000)
    os.utime(folder / "user_model.py", (stamp, stamp))


def test_every_model_gets_its_own_machine_code_in_every_order(tmp_path: Path) -> None:
    user_dir = tmp_path / "user"
    user_dir.mkdir()
    _write_user_model(user_dir, 0.5)
    everything = ["ardrone", "velocity", "user"]
    cache = tmp_path / "cache"
    orders = (["velocity"], ["ardrone"], ["user"], everything, everything[::-1])

    def in_turn() -> list[dict[str, dict[str, object]]]:  # one cache, one process after another
        return [_probe(order, cache, user_dir) for order in orders]

    # (the interpreter's answers, with no cache, come meanwhile)
    want, runs = side_by_side(
        lambda: _probe(everything, tmp_path / "unused", user_dir, jit=False), in_turn
    )
    # the velocity vehicle 0.5 m from the wall at 2.5 m/s must be constrained, not "free"
    assert want["velocity"]["status"] != "free"
    for order, got in zip(orders, runs, strict=True):
        for name in order:
            _same(got[name], want[name], f"{order}: {name}")


def test_an_edited_user_kernel_is_compiled_anew(tmp_path: Path) -> None:
    user_dir = tmp_path / "user"
    user_dir.mkdir()
    cache = tmp_path / "cache"
    _write_user_model(user_dir, 0.5)
    first = _probe(["user"], cache, user_dir)["user"]
    _write_user_model(user_dir, 1.5)
    want = _probe(["user"], tmp_path / "unused", user_dir, jit=False)["user"]
    got = _probe(["user"], cache, user_dir)["user"]
    _same(got, want, "edited kernel")
    assert not np.allclose(first["path"], got["path"])


@pytest.mark.parametrize("model", ["ardrone", "velocity"])
def test_closure_cache_keys_are_the_same_in_every_process(model: str) -> None:
    """A closure whose cache key changed per process was compiled anew in every process (and
    added one more entry to __pycache__): the keys numba computes must not change."""
    script = f"""
import hashlib, json
from numba.core.serialize import dumps
from avoidance import models
cls = models.ArDroneModel if {model!r} == "ardrone" else models.VelocityModel
kernels = [*cls.integrators[:6], cls._filter_loop]
keys = {{}}
for d in kernels:
    cells = d.py_func.__closure__
    keys[d.py_func.__qualname__] = hashlib.sha256(
        dumps(tuple(c.cell_contents for c in cells))).hexdigest()
print(json.dumps(keys))
"""

    def keys() -> dict[str, str]:
        proc = subprocess.run(
            [sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=120
        )
        assert proc.returncode == 0, proc.stderr
        return dict(json.loads(proc.stdout))

    first, second = keys(), keys()
    assert len(first) == 7  # six integrators and the filter loop, each named for the model
    assert all(model in name for name in first)
    assert first == second
