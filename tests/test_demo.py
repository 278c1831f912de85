"""The paper's experiment (issue 3, sections 2-3): estimation models and the demo, fast versions.

One shortened demo run (``quick=True``) is shared by the tests that read its report; the model
tests evaluate the model equations eagerly. No timing assertions.
"""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ped_jax as pj
import ped_jax.aircraft as ac
from ped_jax.aircraft import _demo

D2R = math.pi / 180.0
RUN_KEYS = ("iterations", "iterations_to_final", "converged", "status", "start_offset_pct",
            "final_offset_pct", "cr_std_pct")


@pytest.fixture(scope="module")
def record():
    return ac.simulate_3211(seed=0, noise=True)


@pytest.fixture(scope="module")
def models(record):
    return ac.linear_model(record), ac.nonlinear_model(record)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    lines = []
    report = _demo.run(out_dir=out, quick=True, print_fn=lines.append)
    return out, report, lines


def _finite(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


# -- the estimation models ------------------------------------------------------------------
def test_models_carry_every_table1_derivative(record, models):
    ref = ac.table1_reference(record)
    assert len(ac.TABLE1_NAMES) == 32 and ref["CN_nz"] == 0.0 and ref["Cm_nz"] == 0.0
    assert ref["CN_alpha"] == pytest.approx(3.500, abs=5e-4)
    for m in models:
        assert m.parameter_names == ac.TABLE1_NAMES
        free = [n for n, p in m.parameters.items() if p.free]
        assert tuple(free) == ac.ESTIMATED
        for n, p in m.parameters.items():
            assert p.value == ref[n]
    start = ac.start_values(ref)
    assert start["Cm_eta_can"] == pytest.approx(2.25 * ref["Cm_eta_can"])
    assert start["CN_alpha"] == pytest.approx(1.62 * ref["CN_alpha"])


def test_trim_is_an_equilibrium_and_linear_is_the_linearisation(record, models):
    lin, nl = models
    c = ac.trim_constants(record)
    p = {k: jnp.float64(v) for k, v in nl.default_params().items()}
    x0 = jnp.asarray([c.x0[s] for s in nl.states])
    u0 = jnp.asarray(c.surfaces0)
    assert np.max(np.abs(np.asarray(nl.state_fn(x0, u0, p)))) < 1e-12
    assert np.max(np.abs(np.asarray(lin.state_fn(x0[:4], u0, p)))) < 1e-15
    F, G, H, _ = ac.linear_matrices(lin)
    jac = jax.jit(lambda x, u: (jax.jacfwd(nl.state_fn, (0, 1))(x, u, p), jax.jacfwd(nl.output_fn)(x, u, p)))
    (Fn, Gn), Hn = jac(x0, u0)
    Fn, Gn, Hn = np.asarray(Fn)[:4, :4], np.asarray(Gn)[:4], np.asarray(Hn)[:, :4]
    np.testing.assert_allclose(Fn, F, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(Gn, G, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(Hn, H, rtol=1e-9, atol=1e-12)
    # the estimation model is as unstable as the airframe: time to double 0.2 s
    lam = np.max(np.linalg.eigvals(F).real)
    assert math.log(2) / lam == pytest.approx(ac.time_to_double(record.trim), rel=1e-3)


def test_nonlinear_and_linear_agree_near_trim(record, models):
    lin, nl = models
    c = ac.trim_constants(record)
    p = {k: jnp.float64(v) for k, v in nl.default_params().items()}
    x0 = np.array([c.x0[s] for s in nl.states])
    u0 = np.asarray(c.surfaces0)
    dx = np.array([1.0 * D2R, 2.0 * D2R, 0.5 * D2R, 1.0, 0.0])
    du = np.array([-1.0, 0.5, 0.5, 0.5, 0.5, 0.2]) * D2R
    rel = []
    for eps in (1e-1, 1e-2):
        x, u = jnp.asarray(x0 + eps * dx), jnp.asarray(u0 + eps * du)
        fl = np.asarray(lin.state_fn(x[:4], u, p))
        fn = np.asarray(nl.state_fn(x, u, p))[:4]
        yl, yn = np.asarray(lin.output_fn(x[:4], u, p)), np.asarray(nl.output_fn(x, u, p))
        rel.append(np.max(np.abs(fn - fl)) / np.max(np.abs(fl)))
        assert np.max(np.abs(yn - yl)) < 1e-3 * eps  # nz differs at second order only
    assert rel[1] < 1e-2 and rel[1] < 0.2 * rel[0]  # the difference is second order


def test_models_reproduce_the_linearised_coefficients(record, models):
    """At the true states and surfaces, the models' nz and qdot are those of the linearised data set."""
    ch = record.clean
    lc = ac.linearised_coefficients(record)
    c = ac.trim_constants(record)
    U = jnp.asarray(record.inputs(noisy=False))
    qs = np.asarray(ch.qbar) * c.S
    for m, tol_nz in zip(models, (3e-3, 2e-4)):
        X = jnp.stack([jnp.asarray(getattr(ch, s)) for s in m.states], axis=1)
        p = {k: jnp.float64(v) for k, v in m.default_params().items()}
        ev = jax.jit(jax.vmap(lambda x, u: (m.output_fn(x, u, p)[4], m.state_fn(x, u, p)[1])))
        nz, qdot = (np.asarray(a) for a in ev(X, U))
        nz_ref = qs * np.asarray(lc["CN"]) / (c.mass * c.g)
        qdot_ref = qs * c.cbar * np.asarray(lc["Cm"]) / c.Iy
        assert np.sqrt(np.mean((nz - nz_ref) ** 2)) < tol_nz, m.name
        assert np.sqrt(np.mean((qdot - qdot_ref) ** 2)) < 0.05 * np.std(qdot_ref), m.name
        # and the truth differs from them by the linearisation error only (~0.6 % CN, ~6 % Cm)
        assert np.sqrt(np.mean((nz - np.asarray(ch.nz)) ** 2)) < 0.02 * np.std(np.asarray(ch.nz))
        assert np.sqrt(np.mean((qdot - np.asarray(ch.qdot)) ** 2)) < 0.1 * np.std(np.asarray(ch.qdot))


def test_decoupled_reference_model_follows_the_data(record, models):
    lin, _ = models
    man = ac.maneuver_from_record(record, lin)
    assert man.n_samples == 236 and man.initial_state["alpha"] == pytest.approx(
        float(np.mean(np.asarray(record.noisy.alpha)[:24])))
    sim = pj.simulate(lin, man, coupling="decoupled")
    assert not sim.diverged
    for o, frac in (("alpha", 0.1), ("theta", 0.1), ("nz", 0.05), ("q", 0.3)):
        rms = np.sqrt(np.mean((sim.output(o) - man.outputs[o]) ** 2))
        assert rms < frac * np.std(man.outputs[o]), o


# -- the demo --------------------------------------------------------------------------------
def test_demo_writes_every_file(demo):
    out, report, lines = demo
    for name in _demo.FILES:
        path = out / name
        assert path.is_file() and path.stat().st_size > 0, name
    for name in _demo.FIGURES:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert json.loads((out / "report.json").read_text())["runs"].keys() == set(_demo.RUNS)
    table = (out / "table1.md").read_text()
    for n in ac.TABLE1_NAMES:
        assert f"| {n} |" in table
    assert any("== run coupled" in ln for ln in lines) and any("targets:" in ln for ln in lines)


def test_demo_report_keys_are_present_and_finite(demo):
    _, report, _ = demo
    assert 0.15 <= report["time_to_double_s"] <= 0.3
    assert _finite(report["wall_time_s"]) and report["wall_time_s"] > 0
    assert set(ac.REFERENCE_NAMES) <= set(report["reference"])
    assert all(_finite(v) for v in report["reference"].values())
    cr = report["coupled_reference_run"]
    assert cr["diverged"] is True
    assert _finite(cr["time_s"]) and 0.0 < cr["time_s"] <= 236 * 0.0125
    assert _finite(cr["max_abs_q_deg_s"]) and cr["max_abs_q_deg_s"] > 50.0
    for key in _demo.RUNS:
        run = report["runs"][key]
        for k in RUN_KEYS:
            assert k in run, (key, k)
        assert isinstance(run["iterations"], int) and run["iterations"] >= 1
        assert isinstance(run["converged"], bool) and isinstance(run["status"], str)
        assert isinstance(run["iterations_to_final"], int)
        for k in ("start_offset_pct", "final_offset_pct", "cr_std_pct"):
            assert set(run[k]) == set(ac.ESTIMATED) and all(_finite(v) for v in run[k].values()), (key, k)
        assert run["start_offset_pct"] == pytest.approx(ac.START_OFFSETS_PCT)


def test_decoupled_converges_and_coupled_reports_divergence(demo):
    _, report, _ = demo
    runs = report["runs"]
    dec = runs["decoupled"]
    assert dec["converged"] and dec["status"] == "converged"
    assert dec["iterations_to_final"] <= 5
    assert abs(dec["final_offset_pct"]["CN_alpha"]) < 2.0
    for n in ac.ESTIMATED:  # every estimate moved towards its reference
        assert abs(dec["final_offset_pct"][n]) < abs(dec["start_offset_pct"][n])
    assert runs["nonlinear_kinematics"]["converged"] and runs["q_decoupled"]["converged"]
    cpl = runs["coupled"]
    assert cpl["fallback"] and "coupled" in cpl["fallback"]
    assert [s["status"] for s in cpl["stages"]][1] == "diverged"
    assert cpl["divergence"]["state"] == "q" and cpl["final_coupling"] == "decoupled"
    assert dec["final_offset_pct"] == cpl["final_offset_pct"]  # the decoupled stage is final
    assert report["estimates_coupled_simulation"]["diverged"] is True
    assert report["estimates_q_decoupled_simulation"]["diverged"] is False
    # data from the estimation model itself: the paper's < 0.01 % after three iterations
    tgt = report["targets"]["no_model_error_after_3_iterations"]
    assert tgt["met"] and tgt["value_pct"] < 0.01
