"""Prints, as JSON, what every compiled kernel of the named models computes (run as a script).

Used by tests/test_numba_cache.py: the same numbers must come out of a process that loads
kernels from numba's cache (in any order, after any other process filled it) as out of one
with the JIT off. `python tests/cache_probe.py ardrone velocity user` prints one entry per
model; `user` is the model in the module `user_model` (on PYTHONPATH), written by the test.
"""

from __future__ import annotations

import importlib
import json
import sys

import numpy as np


def probe(name: str) -> dict[str, list[float] | str]:
    from avoidance import ArDroneModel, FilterConfig, SafetyFilter, VelocityModel, lab

    if name == "ardrone":
        model = ArDroneModel()
        u = np.array([0.0, 0.0, 0.35])
    elif name == "velocity":
        model = VelocityModel()
        u = np.array([2.0, 0.0, 0.0])
    else:
        model = importlib.import_module("user_model").UserModel()
        u = np.array([1.0, 0.5, 0.0])
    x = np.zeros(model.n_x)
    x[:3] = [2.0, 0.0, 1.2]  # 0.6 m from the clearance of the far wall (x = 3 m)
    x[3] = 2.5
    pr = model.predict(x, u, 1.25, 0.025)
    _, pos, _ = model.predict_path(x, u, 1.25, 0.025)
    adv = model.advance(x, u, 0.02)
    d = SafetyFilter(model, lab(), FilterConfig(tau_s=1.25))(x, u, 0.3)
    return {
        "path": pos[-1].tolist(),
        "sensitivity": pr.gp[-1].ravel().tolist(),
        "advance": adv.tolist(),
        "status": d.status.value,
        "u_safe": d.u_safe.tolist(),
        "nominal_end": d.nominal_path[-1].tolist(),
        "safe_end": d.safe_path[-1].tolist(),
    }


if __name__ == "__main__":
    print(json.dumps({name: probe(name) for name in sys.argv[1:]}))
