"""Flight path reconstruction: the kinematics recover known sensor biases; the HFB-320 record's compatibility."""

import math
import os

import numpy as np
import pytest

import ped_jax as pj
from ped_jax.examples import multistep_3211
from ped_jax.models import flight_path as fp

TRUE = {"b_ax": 0.12, "b_az": -0.08, "b_q": 0.004, "K_V": 1.02, "K_alpha": 0.95, "b_alpha": 0.01}
RECORD = os.environ.get("PED_JAX_HFB320")


def _record(n=300, dt=0.05):
    """A pull-up recorded by biased sensors: the model's own outputs for known biases and scale factors."""
    t = np.arange(n) * dt
    q_true = 0.05 * multistep_3211(t, t_start=1.0, unit=1.0)
    u0, w0, th0 = 100.0, 6.0, 0.06
    # the true specific forces of a slow pull: a_z balances gravity and the rotation, a_x small
    a_x_true = 0.3 * np.sin(0.4 * t) + fp.G * math.sin(th0)
    a_z_true = -fp.G * math.cos(th0) - 0.5 * q_true * u0
    inputs = {"a_x": a_x_true + TRUE["b_ax"], "a_z": a_z_true + TRUE["b_az"], "q": q_true + TRUE["b_q"]}
    blank = pj.Maneuver(t, inputs, {}, initial_state={"u": u0, "w": w0, "theta": th0})
    sim = pj.simulate(fp.model(TRUE), blank)
    assert not sim.diverged
    outputs = {o: sim.output(o) for o in fp.OUTPUTS}
    rec = pj.Maneuver(t, inputs, outputs, name="pull-up")
    return rec, {"u": u0, "w": w0, "theta": th0}


def test_recovers_known_biases_and_scale_factors():
    rec, x0 = _record()
    m = fp.maneuver(pj.Maneuver(rec.time, {}, {**rec.inputs, **rec.outputs}, name="pull-up"))
    assert m.inputs.keys() == {"a_x", "a_z", "q"} and m.initial_state["theta"] == rec["theta"][0]
    # a 10 s pull-up hardly changes the speed: K_V and the initial u would trade places; K_V is held
    r = pj.estimate(fp.model({"K_V": TRUE["K_V"]}), m, fixed=["K_V"], initial_states=["u", "w", "theta"],
                    schedule=[("coupled", 30)])
    assert r.converged, r.summary()
    for n, v in TRUE.items():
        assert r.params[n] == pytest.approx(v, rel=1e-5, abs=1e-8), n
    for s, v in x0.items():
        assert r.maneuver_params["pull-up"][f"x0_{s}"] == pytest.approx(v, rel=1e-5, abs=1e-8)


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match="params: \\['Cmq'\\] are not flight-path parameters"):
        fp.model({"Cmq": 1.0})
    with pytest.raises(ValueError, match="no channel\\(s\\) \\['a_x', 'a_z'\\]"):
        fp.maneuver(pj.Maneuver([0.0, 0.1], {}, {c: [0.0, 0.0] for c in ("V", "alpha", "theta", "q")}))
    with pytest.raises(TypeError, match="record: expected a ped_jax.Maneuver"):
        fp.maneuver({"V": [1.0]})


@pytest.mark.skipif(not RECORD, reason="PED_JAX_HFB320 is not set (the HFB-320 record is optional)")
def test_hfb320_record_is_kinematically_compatible_up_to_small_biases():
    from ped_jax.models import hfb320

    m = fp.maneuver(hfb320.load_record(RECORD))
    r = pj.estimate(fp.model(), m, initial_states=["u", "w", "theta"])
    assert r.converged, r.summary()
    p = r.params
    assert abs(p["b_ax"]) < 0.3 and abs(p["b_az"]) < 0.1 and abs(p["b_q"]) < 1e-3  # m/s^2, rad/s
    assert abs(p["K_V"] - 1) < 0.1 and abs(p["K_alpha"] - 1) < 0.1 and abs(p["b_alpha"]) < 0.1
    assert float(np.sqrt(r.R[1, 1])) < 0.01  # alpha matches the integrated kinematics to 0.6 deg rms
