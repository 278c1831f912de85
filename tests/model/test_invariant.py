"""The invariant behind the method: with exact measurements, decoupling changes nothing."""

import numpy as np
import pytest

import ped_jax as pj
import helpers as H

COUPLINGS = ["decoupled", "q decoupled", "alpha decoupled", [["alpha", "theta"], ["q"]], "coupled"]


def _self_data(model, n, dt, integrator):
    t = np.arange(n) * dt
    eta = H.multistep_3211(t, 0.2, 0.3, 0.001)
    blank = pj.Maneuver(t, {"eta": eta}, {}, initial_state={s: 0.0 for s in model.states})
    sim = pj.simulate(model, blank, integrator=integrator)
    return sim, pj.Maneuver(t, {"eta": eta}, {s: sim.state(s) for s in model.states})


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_exact_measurements_reproduce_the_coupled_simulation(coupling):
    """Euler samples the measured states only at the grid: exact to round-off."""
    model = H.unstable_model()
    sim, man = _self_data(model, H.N_PAPER, H.DT, "euler")
    dec = pj.simulate(model, man, coupling=coupling, integrator="euler")
    scale = np.abs(sim.states).max()
    assert np.abs(dec.states - sim.states).max() <= 1e-9 * scale


@pytest.mark.parametrize("integrator", ["rk4", "rk2"])
def test_rk_mid_interval_interpolation_is_second_order(integrator):
    """RK2/RK4 see y at the mid-point as the mean of two samples (linear), so the
    decoupled run differs from the coupled one by O(h^2): 4x smaller per halving."""
    model = H.unstable_model()
    errs = []
    for k in range(3):
        dt, n = H.DT / 2**k, (H.N_PAPER - 1) * 2**k + 1
        sim, man = _self_data(model, n, dt, integrator)
        dec = pj.simulate(model, man, coupling="decoupled", integrator=integrator)
        errs.append(np.abs(dec.states - sim.states).max() / np.abs(sim.states).max())
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 3.6) & (ratios < 4.4)), (errs, ratios)
    assert errs[0] < 1e-3
