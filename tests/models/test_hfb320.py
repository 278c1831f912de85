"""HFB-320: the model as written on the data sheet; the real record when PED_JAX_HFB320 is set."""

import math
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import ped_jax as pj
from ped_jax.models import hfb320

REPO = Path(__file__).resolve().parents[2]
RECORD = os.environ.get("PED_JAX_HFB320")
needs_record = pytest.mark.skipif(not RECORD, reason="PED_JAX_HFB320 is not set (the HFB-320 record is optional)")


def _sheet(x, u, p):
    """The data sheet's equations, written out again in plain numpy."""
    g, S_m, Sc_Iy, lT_Iy, V0, m, sT, rho, cbar = (9.80665, 4.0280e-3, 8.0027e-4, -7.0153e-6, 104.67, 7472.0,
                                                  0.0524, 0.792, 1.215)
    V, al, th, q = x
    de, Fe = u
    CD = p["CD0"] + p["CDV"] * V / V0 + p["CDal"] * al
    CL = p["CL0"] + p["CLV"] * V / V0 + p["CLal"] * al
    Cm = p["Cm0"] + p["CmV"] * V / V0 + p["Cmal"] * al + p["Cmq"] * q * cbar / V0 + p["Cmde"] * de
    qbar = rho * V**2 / 2
    Vd = -S_m * qbar * CD + Fe * math.cos(al + sT) / m + g * math.sin(al - th)
    ald = -S_m * qbar * CL / V - Fe * math.sin(al + sT) / (m * V) + q + g * math.cos(al - th) / V
    qd = Sc_Iy * qbar * Cm + lT_Iy * Fe
    CX = CL * math.sin(al) - CD * math.cos(al)
    CZ = -CL * math.cos(al) - CD * math.sin(al)
    ax = S_m * qbar * CX + Fe * math.cos(sT) / m
    az = S_m * qbar * CZ - Fe * math.sin(sT) / m
    return np.array([Vd, ald, q, qd]), np.array([V, al, th, q, qd, ax, az])


def test_model_is_the_data_sheet():
    model = hfb320.model()
    assert model.states == ("V", "alpha", "theta", "q") and model.inputs == ("delta_e", "F_e")
    assert model.outputs == ("V", "alpha", "theta", "q", "qdot", "a_x", "a_z")
    assert model.parameter_names == hfb320.PARAMETERS and len(model.parameters) == 11
    assert model.default_params() == hfb320.START
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = np.array([100.0, 0.1, 0.08, -0.01]) + rng.normal(0, [5, 0.05, 0.05, 0.05])
        u = np.array([-0.01, 11600.0]) + rng.normal(0, [0.01, 200])
        p = {k: v * (1 + 0.3 * rng.normal()) for k, v in hfb320.START.items()}
        pj_ = {k: jnp.float64(v) for k, v in p.items()}
        xd, y = _sheet(x, u, p)
        np.testing.assert_allclose(np.asarray(model.state_fn(jnp.asarray(x), jnp.asarray(u), pj_)), xd, rtol=1e-12)
        np.testing.assert_allclose(np.asarray(model.output_fn(jnp.asarray(x), jnp.asarray(u), pj_)), y, rtol=1e-12)
    with pytest.raises(ValueError, match="not HFB-320 parameters"):
        hfb320.model({"Cnr": 1.0})


def test_record_path_needs_a_path_or_the_variable(monkeypatch):
    monkeypatch.delenv("PED_JAX_HFB320", raising=False)
    with pytest.raises(ValueError, match="PED_JAX_HFB320"):
        hfb320.record_path()


@needs_record
def test_record_loads_with_known_initial_state():
    m = hfb320.load_record(RECORD)
    assert m.n_samples == 601 and m.dt == pytest.approx(0.1, rel=1e-5)
    assert m.time[0] == 0.0 and m.time[-1] == pytest.approx(60.0, abs=1e-4)
    assert m.initial_state == hfb320.INITIAL_STATE
    assert m.units["alpha"] == "rad" and m.units["F_e"] == "N"
    assert abs(m["alpha"][0] - 0.1117975) < 1e-12 and abs(m["F_e"][0] - 11548.70) < 1e-9
    sim = pj.simulate(hfb320.model(), m)
    assert not sim.diverged and np.all(np.isfinite(sim.outputs))
    np.testing.assert_allclose(sim.states[0], [106.023, 0.111685, 0.104887, -0.00332659])


@needs_record
def test_estimate_on_the_real_record():
    """Coupled Gauss-Newton from the customary start (one stage: one compile, a few seconds)."""
    m = hfb320.load_record(RECORD)
    r = pj.estimate(hfb320.model(), m, schedule=[("coupled", 30)])
    assert r.converged and r.coupling == "coupled" and r.iterations <= 30, r.summary()
    p, sd = r.params, r.std
    assert all(math.isfinite(p[n]) and math.isfinite(sd[n]) and sd[n] > 0 for n in r.free)
    # plausible aerodynamics for a business jet: static stability, damping, lift, control
    assert p["Cmq"] < 0 and p["CLal"] > 0 and p["Cmal"] < 0 and p["Cmde"] < 0 and p["CDal"] > 0
    assert 2.0 < p["CLal"] < 6.0 and -60 < p["Cmq"] < -5 and 0 < p["CD0"] < 0.3
    assert max(r.rel_std_pct[n] for n in ("CLal", "Cmal", "Cmq", "Cmde")) < 5.0
    assert 0 < r.det_R < 1e-20 and np.all(np.isfinite(r.history.cost))
    assert r.history.cost[-1] < r.history.cost[0]
    assert {(a, b) for a, b, _ in r.high_correlations} <= {("CD0", "CDV"), ("CL0", "CLV"), ("Cm0", "CmV")}
    # real data leave coloured residuals: flagged, and the corrected CR bounds are 2-6x the classical
    d = r.residual_diagnostics
    assert d.coloured == r.outputs and min(d.lag1[o] for o in ("V", "alpha", "theta", "q")) > 0.9
    assert all(2 * sd[n] < r.std_corrected[n] < 8 * sd[n] for n in r.free)
    assert "residuals: COLOURED" in r.summary()
