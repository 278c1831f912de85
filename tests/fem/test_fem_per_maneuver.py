"""Per-maneuver initial states and biases in the filter error method: the names, tables, plots and JSON
of :func:`ped_jax.estimate` (issue 24, item 6)."""

import helpers as H
import numpy as np
import pytest
from test_fem import START_30, _turbulent_maneuver

import ped_jax as pj
from ped_jax import plot

BIAS = {"alpha": 0.002, "q": -0.003}  # sensor offsets added to the records
PER_MANEUVER = dict(output_biases=["alpha", "q"], initial_states=["alpha"])


def _biased(seed, F=None, name=None):
    """A record of the short period (process noise F, default diag(F_TRUE)) with sensor offsets, its
    initial alpha given 0.01 rad off (the truth starts at 0)."""
    m = _turbulent_maneuver(seed, F=F)
    out = {o: m[o] + BIAS[o] for o in ("alpha", "q")}
    return pj.Maneuver(m.time, m.inputs, out, name=name or m.name, initial_state={"alpha": 0.01, "q": 0.0})


@pytest.fixture(scope="module")
def noisy():
    man = _biased(11)
    return man, pj.estimate_fem(H.stable_model(), man, start=START_30, process_noise=["alpha", "q"], **PER_MANEUVER)


def test_without_process_noise_the_per_maneuver_estimates_are_the_output_error_methods():
    model, man = H.stable_model(), _biased(3, F=np.zeros((2, 2)))
    kw = dict(start=START_30, rtol=1e-12, **PER_MANEUVER)
    oem = pj.estimate(model, man, schedule=[("coupled", 30)], **kw)
    oem = pj.estimate(model, man, schedule=[("coupled", 20)], **{**kw, "start": {**oem.estimates}})  # polished
    fem = pj.estimate_fem(model, man, process_noise={"alpha": 0.0, "q": 0.0}, fixed=("F_alpha", "F_q"), **kw)
    assert oem.converged and fem.converged, (oem.message, fem.message)
    assert fem.maneuver_free == oem.maneuver_free and len(fem.maneuver_free) == 3
    for k in oem.maneuver_free:
        name, m = k[:-1].split("[")
        a, b = fem.maneuver_params[m][name], oem.maneuver_params[m][name]
        assert abs(a - b) < 1e-6 * oem.maneuver_std[m][name], k
        assert abs(fem.maneuver_std[m][name] / oem.maneuver_std[m][name] - 1) < 1e-5, k
        assert fem.maneuver_start[m][name] == oem.maneuver_start[m][name]
    for k in H.STABLE_TRUTH:
        assert abs(fem.params[k] / oem.params[k] - 1) < 1e-8, k
    np.testing.assert_allclose(fem.residuals[0], oem.residuals[0], atol=1e-9)


def test_biases_and_initial_state_are_estimated_with_process_noise(noisy):
    man, fem = noisy
    assert fem.status is pj.Status.CONVERGED, fem.message
    vals, std = fem.maneuver_params[man.name], fem.maneuver_std[man.name]
    names = [q[:-1].split("[")[0] for q in fem.maneuver_free]  # output biases in the order given, then x0
    assert len(names) == 3 and all(np.isfinite(std[n]) and std[n] > 0 for n in names)
    truth = [0.0, BIAS["alpha"], BIAS["q"]]  # x0_alpha first (the layout's order), then the two biases
    z = [(vals[n] - t) / std[n] for n, t in zip(names, truth)]
    assert max(abs(v) for v in z) < 4.0, z
    assert fem.history.maneuver_params.keys() == set(fem.maneuver_free)
    assert fem.correlation.shape == (len(fem.free) + 3,) * 2


def test_summary_json_and_plots_show_the_per_maneuver_parameters(noisy, tmp_path):
    man, fem = noisy
    text = fem.summary()
    rows = [ln.split()[2:] for ln in text.splitlines() if ln.startswith(man.name + " ")]
    named = {q[:-1].split("[")[0] for q in fem.maneuver_free}
    assert {cells[0] for cells in rows} >= named and sum(cells[0] in named for cells in rows) == 3, text
    back = pj.EstimationResult.from_json(fem.to_json(tmp_path / "fem.json"))
    assert back.maneuver_params == fem.maneuver_params and back.maneuver_std == fem.maneuver_std
    assert back.summary() == text
    titled = [ax for ax in plot.convergence(fem).axes if ax.get_title()]
    assert len(titled) == len(fem.free) + 3


def test_a_batch_takes_per_maneuver_parameters_under_each_members_names(noisy):
    man, alone = noisy
    other = _biased(12, name="other")
    results = pj.estimate_fem_batch(H.stable_model(), [man, other], start=START_30, process_noise=["alpha", "q"],
                                    **PER_MANEUVER)
    assert [list(r.maneuver_params) for r in results] == [[man.name], ["other"]]
    for k, v in alone.maneuver_params[man.name].items():
        assert abs(results[0].maneuver_params[man.name][k] - v) < 1e-5 * alone.maneuver_std[man.name][k], k


@pytest.mark.parametrize("kwargs, match", [
    (dict(output_biases=["nope"]), r"^output_biases: 'nope' is not an output"),
    (dict(initial_states={"beta": 0.0}), r"^initial_states: 'beta' is not a state"),
    (dict(output_biases=["q"], start={"bias_alpha": 0.1}), r"^start: \['bias_alpha'\] are not parameters .*bias_q"),
])
def test_bad_per_maneuver_options_name_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        pj.estimate_fem(H.stable_model(), _turbulent_maneuver(0, n=50), process_noise=["q"], **kwargs)


def test_the_per_maneuver_names_are_the_output_error_methods():
    """The names come from the output error method's layout, so the two never disagree."""
    man = _turbulent_maneuver(0, n=50)
    kw = dict(output_biases=["q"], state_biases=["alpha"], initial_states=["q"])
    with pytest.raises(ValueError) as fem_err:
        pj.estimate_fem(H.stable_model(), man, process_noise=["q"], start={"nope": 1.0}, **kw)
    with pytest.raises(ValueError) as oem_err:
        pj.estimate(H.stable_model(), man, start={"nope": 1.0}, **kw)
    listed = str(oem_err.value).rsplit("per-maneuver ", 1)[1]
    assert listed in str(fem_err.value), (str(fem_err.value), listed)
