"""estimate_batch's default lane count: as many lanes as half the free device memory holds."""

import jax
import pytest

from ped_jax import examples
from ped_jax._seam import estimate_batch_rounds

NOISE = {"alpha": 2e-4, "q": 5e-4, "theta": 2e-4}
KW = {"start": {k: 1.3 * v for k, v in examples.UNSTABLE_TRUTH.items()}, "schedule": "decoupled"}
MS = [examples.unstable_linear_maneuver(n=80, noise=NOISE, seed=k, name=f"m{k}") for k in range(3)]


def _run(memory_bytes):
    return estimate_batch_rounds(examples.unstable_linear_model(), MS, memory_bytes=memory_bytes,
                                 devices=jax.devices()[:1], **KW)


@pytest.fixture(scope="module")
def unlimited():
    return _run(10**15)


def _assert_equal(results, reference):
    assert [r.maneuvers for r in results] == [r.maneuvers for r in reference]  # input order
    for r, ref in zip(results, reference):
        assert r.iterations == ref.iterations
        for k in ref.free:
            assert r.params[k] == pytest.approx(ref.params[k], rel=1e-12, abs=0)
            assert r.std[k] == pytest.approx(ref.std[k], rel=1e-12, abs=0)


def test_memory_sets_the_lanes(unlimited):
    """Lanes: the device count times the largest power of two that half the budget holds."""
    results, stats = unlimited
    lane = stats["lane_bytes"]
    assert lane > 0 and stats["lane_buckets"] == (4,)  # 3 maneuvers: the smallest bucket
    two, st2 = _run(2 * 2 * lane)  # half of it holds two lanes exactly
    assert st2["lane_buckets"] == (2,) and st2["lane_bytes"] == lane
    assert st2["rounds"] > stats["rounds"]  # the third maneuver waited for a lane
    _assert_equal(two, results)
    one, st1 = _run(2 * 2 * lane - 1)  # a byte less: one lane
    assert st1["lane_buckets"] == (1,)
    _assert_equal(one, results)


def test_memory_below_one_lane_runs_one_lane_per_device(unlimited):
    """A budget that holds no lane at all still runs, on the minimum: one lane per device."""
    results, _ = unlimited
    for budget in (0, 1000):
        got, stats = _run(budget)
        assert stats["lane_buckets"] == (1,)
        _assert_equal(got, results)


def test_batch_size_overrides_memory(unlimited):
    results, _ = unlimited
    got, st = estimate_batch_rounds(examples.unstable_linear_model(), MS, batch_size=2, memory_bytes=0,
                                    devices=jax.devices()[:1], **KW)
    assert st["lane_buckets"] == (4,) and st["lane_bytes"] is None  # memory not read; MIN_LANES
    _assert_equal(got, results)


def test_memory_bytes_bad_input():
    with pytest.raises(ValueError, match="memory_bytes"):
        _run(-1)
