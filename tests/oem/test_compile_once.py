"""One compiled program per model structure: count traces, never time them."""

import os
import subprocess
import sys
import textwrap

import pytest

import ped_jax as pj
import helpers as H
from ped_jax._seam import trace_counts

START = H.offsets(H.UNSTABLE_TRUTH, {"Za": 60.0, "Zeta": 50.0, "Ma": 70.0, "Mq": 100.0, "Meta": 125.0})


@pytest.fixture(scope="module")
def maneuver():
    return H.unstable_maneuver()


def _traces():
    return trace_counts()["solve"]


def test_every_schedule_and_coupling_shares_one_of_two_programs(maneuver):
    """A schedule that decouples anywhere takes KO as data; one that is coupled throughout
    holds the plain equations only: two programs per model, each serving all its schedules."""
    model = H.unstable_model()
    n = _traces()
    pj.estimate(model, maneuver, start=START, schedule=[("decoupled", 3)])
    pj.estimate(model, maneuver, start=START, schedule=[("coupled", 3)])
    assert _traces() <= n + 2
    n = _traces()
    schedules = [None, [("coupled", 5)], [("q decoupled", 6)], [("decoupled", 2), ("q decoupled", 4)],
                 [("decoupled", 2), ("q decoupled", 2), ("coupled", 3)], [(pj.Coupling.decouple(model.states, "alpha"), 4)],
                 [("coupled", 2), ("coupled", 4)]]
    for sched in schedules:
        r = pj.estimate(model, maneuver, start=START, schedule=sched)
        assert r.history.params["Ma"].size > 0
    assert _traces() == n, "a schedule or coupling of the same model compiled again"


def test_a_rebuilt_identical_model_does_not_recompile(maneuver):
    pj.estimate(H.unstable_model(), maneuver, start=START)
    n = _traces()
    for build in (H.unstable_model, lambda: H.unstable_model().with_parameters({"Ma": 30.0}),
                  lambda: pj.examples.unstable_linear_model({"Mq": -2.0})):
        r = pj.estimate(build(), maneuver, start=START)
        assert r.converged
    assert _traces() == n, "an identical model built again compiled again"


def test_new_start_values_bounds_and_tolerance_do_not_recompile(maneuver):
    model = H.unstable_model()
    pj.estimate(model, maneuver, start=START, rtol=1e-6)
    n = _traces()
    bounded = model.with_parameters({"Mq": pj.Parameter(-2.0, bounds=(-10.0, 0.0))})
    bounded2 = model.with_parameters({"Mq": pj.Parameter(-2.5, bounds=(-20.0, 1.0))})
    pj.estimate(bounded, maneuver, start={k: v for k, v in START.items() if k != "Mq"})
    n_bounded = _traces()
    assert n_bounded == n + 1  # a bounded parameter is another transform: one program
    r = pj.estimate(bounded2, maneuver, start={k: v for k, v in START.items() if k != "Mq"}, rtol=1e-8)
    pj.estimate(model, maneuver, start={k: 0.9 * v for k, v in START.items()}, rtol=1e-4)
    assert _traces() == n_bounded, "new start values, bound values or rtol compiled again"
    assert -20.0 < r.params["Mq"] < 1.0


def test_a_different_model_does_compile(maneuver):
    pj.estimate(H.unstable_model(), maneuver, start=START)
    n = _traces()
    other = H.unstable_model()
    changed = pj.LinearModel(other.states, other.inputs, other.outputs, other.default_params(),
                             F=[["Za", 1.0, 0.0], ["Ma", "Mq", 0.0], [0.0, 1.0, 0.1]],
                             G=[["Zeta"], ["Meta"], [0.0]])
    pj.estimate(changed, maneuver, start=START)
    assert _traces() == n + 1  # F changed: a new program, not the old one reused


def test_estimate_with_per_maneuver_parameters_compiles_once_per_layout(maneuver):
    model = H.unstable_model()
    kw = dict(start=START, output_biases=["alpha"], initial_states=["q"])
    pj.estimate(model, maneuver, **kw)
    n = _traces()
    renamed = maneuver.with_outputs({}, name="another name")
    pj.estimate(H.unstable_model(), renamed, **{**kw, "start": {**START, "bias_alpha": 1e-3}})
    assert _traces() == n


def test_a_second_process_loads_from_the_persistent_cache(tmp_path):
    script = textwrap.dedent("""
        import sys, json
        sys.path.insert(0, sys.argv[1])
        import jax
        hits = []
        jax.monitoring.register_event_listener(lambda name, **kw: hits.append(name))
        import ped_jax as pj, helpers as H
        r = pj.estimate(H.stable_model(), H.stable_maneuver(n=100), schedule=[("coupled", 5)])
        print(json.dumps({"hits": sum("cache_hits" in h for h in hits),
                          "misses": sum("cache_misses" in h for h in hits), "status": r.status.value}))
    """)
    env = {**os.environ, "PED_JAX_CACHE_DIR": str(tmp_path / "cache")}
    tests = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    runs = [subprocess.run([sys.executable, "-c", script, tests], env=env, capture_output=True, text=True,
                           timeout=300) for _ in range(2)]
    import json
    out = [json.loads(r.stdout.strip().splitlines()[-1]) for r in runs]
    assert [o["status"] for o in out] == ["converged", "converged"]
    assert any((tmp_path / "cache").iterdir())
    # The first process compiles and stores; the second loads what the first stored.
    assert out[0]["misses"] > 0 and out[1]["misses"] == 0 and out[1]["hits"] >= out[0]["misses"], out


def test_cache_switch_off(tmp_path):
    script = "import ped_jax, jax; print(jax.config.jax_compilation_cache_dir)"
    env = {**os.environ, "PED_JAX_CACHE_DIR": "off"}
    r = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert r.stdout.strip() == "None"
    env = {**os.environ, "PED_JAX_CACHE_DIR": str(tmp_path / "here")}
    r = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert r.stdout.strip() == str(tmp_path / "here")


def test_bounded_history(maneuver):
    with pytest.raises(ValueError, match="schedule: 4000000 iterations"):
        pj.estimate(H.unstable_model(), maneuver, schedule=[("coupled", 4 * 10**6)])


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="the memory-map limit is Linux's")
def test_compiled_programs_are_dropped_near_the_memory_map_limit(caplog):
    """Each CPU executable maps its code in regions of its own; past half of vm.max_map_count
    the programs are dropped (a process that reached the limit died inside LLVM)."""
    import jax
    import jax.numpy as jnp
    from ped_jax._seam import release_near_map_limit

    f = jax.jit(lambda x: jnp.sin(x) * 3.0)
    f(jnp.ones(3))
    assert f._cache_size() == 1
    assert not release_near_map_limit(every_s=0.0, limit=10 ** 9) and f._cache_size() == 1
    with caplog.at_level("WARNING", logger="ped_jax"):
        assert release_near_map_limit(every_s=0.0, limit=20)
    assert f._cache_size() == 0 and "vm.max_map_count" in caplog.text
    assert not release_near_map_limit(every_s=3600.0, limit=20)  # checked at most once an hour here
