"""estimate_batch: rounds, lanes refilled as members converge, sharding over devices."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ped_jax as pj
from ped_jax._seam import estimate_batch_rounds, trace_counts

from helpers import (NONLINEAR_TRUTH, STABLE_TRUTH, TEST_XLA_FLAGS, nonlinear_maneuver, nonlinear_model,
                     offsets, stable_maneuver, stable_model, with_noise)

REPO = Path(__file__).resolve().parents[2]


def _spread(n=24, samples=200):
    """Maneuvers whose estimations need from 6 to 24 iterations (noise from 1e-4 to 1e-1)."""
    man = stable_maneuver(n=samples)
    return [with_noise(man, {"alpha": 10 ** (-4 + 3 * k / (n - 1)), "q": 2 * 10 ** (-4 + 3 * k / (n - 1))}, k)
            for k in range(n)]


START = offsets(STABLE_TRUTH, {k: 60.0 for k in STABLE_TRUTH})


@pytest.fixture(scope="module")
def spread():
    return _spread()


@pytest.mark.parametrize("method", ["gauss-newton", "levenberg-marquardt"])
def test_rounds_equal_single_estimates(spread, method):
    seen = []
    batch = pj.estimate_batch(stable_model(), spread, start=START, method=method, batch_size=8,
                              on_result=lambda i, r: seen.append((i, r)))
    assert sorted(i for i, _ in seen) == list(range(len(spread)))
    assert all(batch[i] is r for i, r in seen)
    for i in (0, 13, 21):  # 6, 9 and 24 iterations
        one = pj.estimate(stable_model(), spread[i], start=START, method=method)
        b = batch[i]
        assert (b.status, b.iterations, b.coupling) == (one.status, one.iterations, one.coupling)
        for k in one.free:
            assert b.params[k] == pytest.approx(one.params[k], rel=1e-12, abs=0)
            assert b.std[k] == pytest.approx(one.std[k], rel=1e-9)
        for k in one.free:
            np.testing.assert_allclose(b.history.params[k], one.history.params[k], rtol=1e-12)
        np.testing.assert_allclose(b.history.cost, one.history.cost, rtol=1e-12)


def test_nonlinear_rounds_equal_single_estimates():
    """A Model whose coupled equations differ in form from its decoupled ones: the lanes take
    the plain (coupled) equations only in rounds where every lane is coupled.  With 4 lanes
    for 12 members, fresh members join in stage 0 beside coupled ones."""
    man = nonlinear_maneuver()
    ms = [with_noise(man, {"alpha": 10 ** (-4 + 2 * k / 11), "q": 2 * 10 ** (-4 + 2 * k / 11)}, k)
          for k in range(12)]
    start = offsets(NONLINEAR_TRUTH, {k: 30.0 for k in NONLINEAR_TRUTH})
    batch, st = estimate_batch_rounds(nonlinear_model(), ms, start=start, batch_size=4)
    assert st["rounds"] > 3 and st["lane_buckets"][0] == 4
    for i in (0, 5, 11):
        one = pj.estimate(nonlinear_model(), ms[i], start=start)
        b = batch[i]
        assert one.coupling == "coupled" and one.stages[0].coupling == "decoupled"
        assert (b.status, b.iterations, b.coupling) == (one.status, one.iterations, one.coupling)
        for k in one.free:
            np.testing.assert_allclose(b.history.params[k], one.history.params[k], rtol=1e-12)
            assert b.std[k] == pytest.approx(one.std[k], rel=1e-9)
        np.testing.assert_allclose(b.history.cost, one.history.cost, rtol=1e-12)


def test_rounds_do_not_wait_for_the_slowest():
    spread = _spread(64)
    rounds, st = estimate_batch_rounds(stable_model(), spread, start=START)
    plain, st1 = estimate_batch_rounds(stable_model(), spread, start=START, passes_per_round=None)
    its = [r.iterations for r in rounds]
    assert min(its) <= 7 and max(its) >= 20  # the case has a spread to exploit
    assert st["member_passes"] == st1["member_passes"]  # the same work, as each member needs it
    assert st1["lane_passes"] >= 2.0 * st1["member_passes"]  # a plain vmap waits for the slowest
    assert st["lane_buckets"] == (64, 32, 16)  # the tail gathered into smaller buckets
    assert st["lane_passes"] <= 1.3 * st["member_passes"]  # the target (measured 1.19)
    assert [r.params for r in rounds] == [r.params for r in plain]


def test_batch_shapes_compile_once(spread):
    kw = dict(start=START, schedule=[("coupled", 20)])
    pj.estimate_batch(stable_model(), spread[:10], **kw)
    n = trace_counts()["solve_batch"]
    pj.estimate_batch(stable_model(), spread[10:20], **kw)  # new data, same shapes
    pj.estimate_batch(stable_model(), spread[12:21], **kw)  # 9 members: the same buckets
    assert trace_counts()["solve_batch"] == n


def test_batch_bad_input(spread):
    with pytest.raises(ValueError, match="batch_size"):
        pj.estimate_batch(stable_model(), spread[:2], batch_size=0)
    with pytest.raises(TypeError, match="on_result"):
        pj.estimate_batch(stable_model(), spread[:2], on_result=3)


_SHARDED = """
import sys
sys.path[:0] = [{tests!r}, {tests!r} + "/batch"]
import jax, numpy as np
from ped_jax._seam import estimate_batch_rounds
from test_batch import START, _spread
from helpers import stable_model
assert len(jax.devices()) == 2, jax.devices()
ms = _spread(12, 120)
# both devices named: by default a 2-core CPU gets one (see ped_jax._batch._rounds.default_devices)
a, sa = estimate_batch_rounds(stable_model(), ms, start=START, batch_size=4, devices=jax.devices())
b, sb = estimate_batch_rounds(stable_model(), ms, start=START, batch_size=4, devices=jax.devices()[:1])
assert [r.iterations for r in a] == [r.iterations for r in b]
worst = max(abs(x.params[k] - y.params[k]) / abs(y.params[k]) for x, y in zip(a, b) for k in y.free)
worst_std = max(abs(x.std[k] - y.std[k]) / abs(y.std[k]) for x, y in zip(a, b) for k in y.free)
print("WORST", worst, worst_std, sa["lane_buckets"])
"""


def test_sharded_equals_unsharded():
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count=2 {TEST_XLA_FLAGS}",
           "PED_JAX_CACHE_DIR": "off"}
    r = subprocess.run([sys.executable, "-c", _SHARDED.format(tests=str(REPO / "tests"))], env=env,
                       capture_output=True, text=True, timeout=300, cwd=REPO)
    assert r.returncode == 0, r.stderr[-3000:]
    worst, worst_std = (float(x) for x in r.stdout.split("WORST")[1].split()[:2])
    assert worst <= 1e-12 and worst_std <= 1e-12
