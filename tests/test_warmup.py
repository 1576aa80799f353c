"""warm_up loads every kernel a flight reaches: nothing is compiled or loaded in the loop after it.

Run the way it matters, in fresh processes from an empty cache: the first warm-up compiles and
says so (cold), flights after it (adversarial campaign runs, random states with unavoidable
collisions, states inside the clearance and behind faces, a velocity vehicle at 7 m/s over a
3.5 s horizon in the 37 m walls of apex-30, where the scaled start bisects, and at 1.25 s with
a 2 m clearance, where the fallback search runs and the warm-up's probe room must grow with
the clearance) add no compiled code, and a second process finds everything in the cache (not cold).
"""

from __future__ import annotations

from pathlib import Path

from tests.conftest import json_from_process

SCRIPT = r"""
import json, sys
import numpy as np
from avoidance import ArDroneModel, FilterConfig, SafetyFilter, VelocityModel, lab
from groundstation.closedloop import run_closed_loop
from groundstation.warmup import loaded_overloads, warm_up
from groundstation.bench import _random_states
from groundstation.campaign import fly_one

out = {}
for name in sys.argv[1:]:
    if name == "velocity-fast":  # 7 m/s in the 37 m walls of apex-30, tau 3.5: the scaled start
        from avoidance.models import VelocityParams
        from groundstation.worlds import load_world
        model = VelocityModel(VelocityParams(max_speed_xy_m_s=7.0))
        flt = SafetyFilter(model, load_world("apex-30"), FilterConfig(tau_s=3.5))
        w = warm_up(flt, model)
        before = loaded_overloads()
        for u in ([0.0, 7.0, 0.0], [7.0, 7.0, 0.0], [7.0, -3.0, 0.0]):
            x0 = np.array([0.0, 10.0, 2.0, 0.0, 0.0, 0.0])
            run_closed_loop(flt, x0, lambda t, x, u=np.array(u): u, 6.0)
        out[name] = {"cold": w.cold, "compiled": w.compiled, "loaded": w.loaded,
                     "seconds": w.seconds, "added": loaded_overloads() - before}
        continue
    if name == "velocity-wide":  # the same at tau 1.25 with a 2 m clearance (ArduCopter's trials)
        from avoidance.models import VelocityParams
        from groundstation.worlds import load_world
        model = VelocityModel(VelocityParams(max_speed_xy_m_s=7.0))
        config = FilterConfig(tau_s=1.25, margin_m=1.7)
        flt = SafetyFilter(model, load_world("apex-30"), config)
        w = warm_up(flt, model)
        before = loaded_overloads()
        for u in ([0.0, 7.0, 0.0], [7.0, 7.0, 0.0], [-7.0, 7.0, 0.0], [7.0, -3.0, 0.0]):
            x0 = np.array([0.0, 10.0, 3.0, 0.0, 0.0, 0.0])
            run_closed_loop(flt, x0, lambda t, x, u=np.array(u): u, 8.0)
        out[name] = {"cold": w.cold, "compiled": w.compiled, "loaded": w.loaded,
                     "seconds": w.seconds, "added": loaded_overloads() - before}
        continue
    model = ArDroneModel() if name == "ardrone" else VelocityModel()
    flt = SafetyFilter(model, lab(), FilterConfig(tau_s=1.0 if name == "velocity" else 1.25))
    rng = np.random.default_rng(3)
    samples = _random_states(flt, 150, rng)  # (drawing them runs kernels of its own)
    inside = _random_states(flt, 60, rng)
    w = warm_up(flt, model)
    before = loaded_overloads()
    for x, u, psi in samples:
        flt(x, u, psi)
    for x, u, psi in inside:
        x = x.copy()
        x[0] = 2.75  # inside the far wall's clearance, or (3.05) behind it
        flt(x, u, psi)
        x[0] = 3.05
        flt(x, u, psi)
    for seed in range(3):
        fly_one("lab", "best", seed, duration_s=3.0, vehicle=name)
    out[name] = {"cold": w.cold, "compiled": w.compiled, "loaded": w.loaded,
                 "seconds": w.seconds, "added": loaded_overloads() - before}
print(json.dumps(out))
"""


def _run(cache: Path, *models: str) -> dict[str, dict[str, object]]:
    return dict(json_from_process(["-c", SCRIPT, *models], cache))


def test_nothing_compiles_after_the_warm_up_cold_or_warm(tmp_path: Path) -> None:
    cold = _run(tmp_path, "velocity-fast", "ardrone", "velocity", "velocity-wide")
    warm = _run(tmp_path, "velocity", "ardrone", "velocity-fast", "velocity-wide")
    for name in ("ardrone", "velocity", "velocity-fast", "velocity-wide"):
        assert cold[name]["added"] == 0, cold
        assert warm[name]["added"] == 0, warm
        assert warm[name]["cold"] is False, warm
    # (velocity-fast shares the velocity vehicle's kernels, loaded before it in that process)
    for name in ("ardrone", "velocity"):
        assert warm[name]["loaded"] > 0, warm
    assert cold["velocity-fast"]["cold"] is True and cold["velocity-fast"]["compiled"] > 0
    assert cold["ardrone"]["cold"] is True and cold["ardrone"]["compiled"] > 0
    # alone in its process, so that no flight before it has loaded what its warm-up must
    alone = _run(tmp_path, "velocity-wide")["velocity-wide"]
    assert alone["added"] == 0 and alone["loaded"] > 0, alone
