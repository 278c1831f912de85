"""The tests run at XLA's lowest backend optimisation level (conftest.py); users' programs at the
default.  The level changes the machine code LLVM makes, not the arithmetic: one estimate of a
nonlinear model and one decoupled-then-q-decoupled estimate of the unstable aircraft, made in a process
at the default level, equal this process's to 1e-12."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

import ped_jax as pj
from ped_jax import examples

from helpers import NONLINEAR_TRUTH, nonlinear_maneuver, nonlinear_model, offsets, unstable_maneuver, with_noise

REPO = Path(__file__).resolve().parents[2]

_CASES = """
import json, sys
sys.path[:0] = [{tests!r}, {tests!r} + "/oem"]  # helpers, and this file
import test_compile_level as T
print(json.dumps(T.cases()))
"""


def cases() -> list[dict]:
    """Estimates, CR std and costs of the two estimates, as JSON-ready dicts."""
    nonlinear = pj.estimate(nonlinear_model(), with_noise(nonlinear_maneuver(), {"alpha": 1e-3, "q": 2e-3}, seed=3),
                            start=offsets(NONLINEAR_TRUTH, {"Ma": 20.0, "Ma3": -30.0, "Mq": 20.0}))
    unstable = pj.estimate(examples.unstable_linear_model(),
                           with_noise(unstable_maneuver(), {"alpha": 2e-4, "q": 5e-4, "theta": 2e-4}, seed=4),
                           start={k: 1.3 * v for k, v in examples.UNSTABLE_TRUTH.items()},
                           schedule=[("decoupled", 4), ("q decoupled", 10)])
    return [dict(status=r.status.value, params=r.params, std=r.std, cost=r.cost) for r in (nonlinear, unstable)]


def test_the_default_level_gives_the_same_estimates():
    assert "xla_backend_optimization_level=0" in os.environ.get("XLA_FLAGS", "")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"} | {"PED_JAX_CACHE_DIR": "off"}
    out = subprocess.run([sys.executable, "-c", _CASES.format(tests=str(REPO / "tests"))], env=env,
                         capture_output=True, text=True, timeout=300, cwd=REPO)
    assert out.returncode == 0, out.stderr[-3000:]
    default, here = json.loads(out.stdout.strip().splitlines()[-1]), cases()
    for d, h in zip(default, here, strict=True):
        assert d["status"] == h["status"] == "converged"
        for field in ("params", "std"):
            for k, v in h[field].items():
                assert abs(d[field][k] - v) <= 1e-12 * abs(v), (field, k, d[field][k], v)
        assert np.isclose(d["cost"], h["cost"], rtol=1e-12, atol=0.0)
