"""Plots render (Agg), carry labels and units, and write non-empty PNG files."""

import numpy as np
import pytest
from matplotlib.figure import Figure

import ped_jax as pj
from ped_jax import plot
import helpers as H

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def case():
    m = H.with_noise(H.stable_maneuver(n=200), {"alpha": 2e-4, "q": 5e-4}, seed=5)
    man = pj.Maneuver(m.time, m.inputs, m.outputs, name="stable 3211",
                      units={"alpha": "rad", "q": "rad/s", "de": "rad"})
    model = H.stable_model()
    start = H.offsets(H.STABLE_TRUTH, {k: 30.0 for k in H.STABLE_TRUTH})
    r = pj.estimate(model, man, start=start, schedule=[("decoupled", 3), ("coupled", 15)])
    assert r.converged
    return model, man, r, start


def _png(path):
    data = path.read_bytes()
    assert data.startswith(PNG) and len(data) > 10_000
    return data


def _texts(fig):
    out = []
    for ax in fig.axes:
        out += [ax.get_ylabel(), ax.get_xlabel(), ax.get_title()]
        out += [t.get_text() for t in ax.texts]
        if ax.get_legend():
            out += [t.get_text() for t in ax.get_legend().get_texts()]
    for lg in fig.legends:
        out += [t.get_text() for t in lg.get_texts()]
    if fig._suptitle is not None:
        out.append(fig._suptitle.get_text())
    return "\n".join(out)


def test_time_histories(case, tmp_path):
    model, man, r, _ = case
    fig = plot.time_histories(r, man, path=tmp_path / "th.png")
    assert isinstance(fig, Figure)
    _png(tmp_path / "th.png")
    text = _texts(fig)
    for label in ("alpha [rad]", "q [rad/s]", "de [rad]", "time [s]", "measured", "model (coupled, converged)",
                  "stable 3211"):
        assert label in text
    assert len(fig.axes) == 3
    top = fig.axes[0]
    np.testing.assert_allclose(top.lines[1].get_ydata(), r.model_outputs[0][:, 0])
    sim = pj.simulate(model, man, params=r.params)
    fig2 = plot.time_histories(sim, man, outputs=["q"], inputs=[])
    assert len(fig2.axes) == 1 and "coupled simulation" in _texts(fig2)


def test_residuals(case, tmp_path):
    _, man, r, _ = case
    fig = plot.residuals(r, man, path=tmp_path / "res.png")
    _png(tmp_path / "res.png")
    text = _texts(fig)
    assert "Δalpha [rad]" in text and "±2σ (from R)" in text and "RMS" in text
    np.testing.assert_allclose(fig.axes[1].lines[0].get_ydata(), r.residuals[0][:, 1])
    bare = plot.residuals(r)  # without the maneuver: sample numbers
    n_out = len(r.outputs)
    assert bare.axes[n_out - 1].get_xlabel() == "sample" and bare.axes[-1].get_xlabel() == "lag [samples]"
    assert len(fig.axes) == 2 * n_out and "autocorrelation (band: ±1.96/√N, white)" in text
    assert len(plot.residuals(r, man, autocorrelation=False).axes) == n_out
    heights = [seg[1, 1] for seg in fig.axes[n_out].collections[0].get_segments()]
    assert heights[0] == 1.0 and abs(heights[1] - r.residual_diagnostics.lag1[r.outputs[0]]) < 1e-12


def test_convergence_marks_stages(case, tmp_path):
    _, man, r, start = case
    fig = plot.convergence(r, path=tmp_path / "conv.png")
    _png(tmp_path / "conv.png")
    text = _texts(fig)
    assert "stage 0: decoupled" in text and "stage 1: coupled" in text and "ML cost" in text and "det R" in text
    for n in r.free:
        assert n in text
    ref = plot.convergence(r, reference=H.STABLE_TRUTH, path=tmp_path / "conv_ref.png")
    _png(tmp_path / "conv_ref.png")
    assert "offset from reference [%]" in _texts(ref)
    # the first point is the start's offset, the last the estimate's
    first_stage, last_stage = ref.axes[0].lines[:2]  # one line per stage and parameter
    n = r.free[0]
    truth = H.STABLE_TRUTH[n]
    assert first_stage.get_ydata()[0] == pytest.approx(100 * (start[n] - truth) / abs(truth))
    assert last_stage.get_ydata()[-1] == pytest.approx(100 * (r.params[n] - truth) / abs(truth))
    with pytest.raises(ValueError, match="reference"):
        plot.convergence(r, reference={"nope": 1.0})


def test_correlation_heat_map(case, tmp_path):
    _, _, r, _ = case
    fig = plot.correlation(r, path=tmp_path / "corr.png")
    _png(tmp_path / "corr.png")
    img = fig.axes[0].images[0].get_array()
    np.testing.assert_allclose(np.asarray(img), r.correlation)
    text = _texts(fig)
    assert "1.00" in text and "correlation coefficient" in text
    assert f"{len(r.high_correlations)} pair(s)" in text or "no pair" in text


def test_compare_coupled_and_decoupled(case, tmp_path):
    model, man, r, start = case
    dec = pj.simulate(model, man, params=r.params, coupling="decoupled")
    sim = pj.simulate(model, man, params=start)
    fig = plot.compare({"coupled": r, "decoupled": dec, "start": sim}, man, path=tmp_path / "cmp.png")
    _png(tmp_path / "cmp.png")
    text = _texts(fig)
    assert "coupled (coupled, converged)" in text and "decoupled (decoupled simulation)" in text
    assert "start (coupled simulation)" in text
    assert len(fig.axes[0].lines) == 4  # measured + three


def test_report_writes_every_plot(case, tmp_path):
    model, man, r, start = case
    paths = plot.report(r, man, tmp_path / "rep", extra={"start": pj.simulate(model, man, params=start)})
    names = sorted(p.name for p in paths)
    assert names == ["compare_stable_3211.png", "convergence.png", "correlation.png",
                     "residuals_stable_3211.png", "time_histories_stable_3211.png"]
    for p in paths:
        _png(p)


def test_wrong_maneuver_is_refused(case):
    _, man, r, _ = case
    short = man.slice(0.0, 1.0)
    with pytest.raises(ValueError, match="not the same data"):
        plot.time_histories(r, short)
    with pytest.raises(TypeError, match="EstimationResult or a Simulation"):
        plot.time_histories({"x": 1}, man)
    with pytest.raises(ValueError, match=r"outputs: \['theta'\] not among"):
        plot.time_histories(r, man, outputs=["theta"])
