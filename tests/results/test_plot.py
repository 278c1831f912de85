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


# -- report quality: degrees, residual frame, grey-print compare, partial reference, stages, vector files --
D = 180.0 / np.pi


def _drawn(fig):
    """Lay the figure out on an Agg canvas; returns its renderer (display coordinates valid)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def _points_inside(box, line) -> bool:
    """Whether any vertex of the line lies in the display-coordinate box."""
    pts = line.get_transform().transform(np.asarray(line.get_xydata(), dtype=float))
    return bool(np.any((pts[:, 0] >= box.x0) & (pts[:, 0] <= box.x1) & (pts[:, 1] >= box.y0) & (pts[:, 1] <= box.y1)))


def test_degrees_scale_data_and_labels(case):
    _, man, r, _ = case
    fig = plot.time_histories(r, man, degrees=True)
    text = _texts(fig)
    assert "alpha [deg]" in text and "q [deg/s]" in text and "de [deg]" in text and "[rad" not in text
    top, _, inp = fig.axes
    np.testing.assert_allclose(top.lines[0].get_ydata(), D * man.outputs["alpha"])
    np.testing.assert_allclose(top.lines[1].get_ydata(), D * r.model_outputs[0][:, 0])
    np.testing.assert_allclose(inp.lines[0].get_ydata(), D * man.inputs["de"])
    only_q = plot.time_histories(r, man, degrees=["q"])
    np.testing.assert_allclose(only_q.axes[0].lines[0].get_ydata(), man.outputs["alpha"])
    np.testing.assert_allclose(only_q.axes[1].lines[0].get_ydata(), D * man.outputs["q"])
    assert only_q.axes[0].get_ylabel() == "alpha [rad]" and only_q.axes[1].get_ylabel() == "q [deg/s]"
    res = plot.residuals(r, man, degrees=True, autocorrelation=False)
    np.testing.assert_allclose(res.axes[1].lines[0].get_ydata(), D * r.residuals[0][:, 1])
    assert res.axes[1].get_ylabel() == "Δq [deg/s]" and "deg/s" in _texts(res)


def test_degrees_follow_given_units_and_refuse_other_units(case):
    _, man, r, _ = case
    bare = pj.Maneuver(man.time, man.inputs, man.outputs, name=man.name)  # no units
    fig = plot.time_histories(r, bare, degrees=True)  # nothing known to be radians: unchanged
    np.testing.assert_allclose(fig.axes[0].lines[0].get_ydata(), man.outputs["alpha"])
    assert fig.axes[0].get_ylabel() == "alpha"
    fig = plot.time_histories(r, bare, degrees=True, units={"alpha": "rad", "de": "m"})
    np.testing.assert_allclose(fig.axes[0].lines[0].get_ydata(), D * man.outputs["alpha"])
    assert [ax.get_ylabel() for ax in fig.axes] == ["alpha [deg]", "q", "de [m]"]
    named = plot.residuals(r, degrees=["alpha"])  # no maneuver, no unit: radians by convention
    np.testing.assert_allclose(named.axes[0].lines[0].get_ydata(), D * r.residuals[0][:, 0])
    assert named.axes[0].get_ylabel() == "Δalpha [deg]"
    with pytest.raises(ValueError, match=r"degrees: \['V'\] not among"):
        plot.time_histories(r, man, degrees=["V"])
    with pytest.raises(ValueError, match="degrees: channels .*'q'.* radian"):
        plot.time_histories(r, man, degrees=["q"], units={"q": "deg/s"})
    with pytest.raises(TypeError, match="degrees"):
        plot.time_histories(r, man, degrees=[1])
    with pytest.raises(TypeError, match="units"):
        plot.time_histories(r, man, units={"alpha": 1})


@pytest.mark.parametrize("acf", [True, False])
def test_residual_statistics_off_the_trace_and_2sigma_in_frame(case, acf):
    _, man, r, _ = case
    fig = plot.residuals(r, man, degrees=True, autocorrelation=acf)
    renderer = _drawn(fig)
    panels = fig.axes[:len(r.outputs)]
    traces = [ax.lines[0] for ax in panels]
    for k, ax in enumerate(panels):
        (stats,) = [t for t in ax.texts if "RMS" in t.get_text()]
        box = stats.get_window_extent(renderer)
        for line in traces:  # covers no trace, of this panel or the one above
            assert not box.overlaps(line.get_window_extent(renderer)) and not _points_inside(box, line)
        lo, hi = ax.get_ylim()
        two_sigma = 2 * D * np.sqrt(np.asarray(r.R)[k, k])
        bands = sorted(float(ln.get_ydata()[0]) for ln in ax.lines if ln.get_linestyle() == "--")
        np.testing.assert_allclose(bands, [-two_sigma, two_sigma])
        assert lo < -two_sigma and two_sigma < hi
        e = traces[k].get_ydata()
        assert lo < e.min() and e.max() < hi


def test_compare_curves_differ_without_colour(case):
    model, man, r, start = case
    dec = pj.simulate(model, man, params=r.params, coupling="decoupled")
    sim = pj.simulate(model, man, params=start)
    fig = plot.compare({"coupled": r, "decoupled": dec, "start": sim}, man)
    for ax in fig.axes[:2]:
        lines = ax.lines
        styles = [(ln.get_linestyle(), ln.get_marker()) for ln in lines]
        assert len({ln.get_linestyle() for ln in lines[1:]}) == 3  # dash patterns differ
        assert len({ln.get_marker() for ln in lines[1:]}) == 3  # and markers
        assert len(set(styles)) == len(lines)  # the measured line differs from all
        assert len({ln.get_color() for ln in lines}) == len(lines)


def test_convergence_partial_reference_shows_every_parameter(case):
    _, _, r, _ = case
    reference = {"Za": H.STABLE_TRUTH["Za"], "Ma": H.STABLE_TRUTH["Ma"], "Mq": 0.0}
    fig = plot.convergence(r, reference=reference)
    top = fig.axes[0]
    assert top.get_ylabel() == "offset from reference [%]"
    assert sorted(t.get_text() for t in top.get_legend().get_texts()) == ["Ma", "Za"]
    titles = {ax.get_title().split(" ")[0]: ax for ax in fig.axes if ax.get_title()}
    assert set(titles) == set(r.free) - {"Za", "Ma"}
    assert set(titles) | {"Za", "Ma"} == set(r.history.params)
    for n, ax in titles.items():  # absolute values, all iterations of every stage
        y = np.concatenate([ln.get_ydata() for ln in ax.lines if ln.get_marker() == "o"])
        np.testing.assert_allclose(y, r.history.params[n])
    assert "(no reference)" in titles["Zde"].get_title() and "(reference 0)" in titles["Mq"].get_title()


@pytest.fixture(scope="module")
def per_maneuver_case():
    """Two maneuvers, each with its initial q and alpha bias; one of them fixed."""
    ms = [H.with_noise(H.stable_maneuver(n=200, name=f"m{k}"), {"alpha": 2e-4, "q": 5e-4}, seed=k)
          for k in (1, 2)]
    r = pj.estimate(H.stable_model(), ms, initial_states=["q"], output_biases=["alpha"],
                    fixed=[f"x0_q[{ms[1].name}]"], schedule=[("decoupled", 3), ("coupled", 15)])
    assert r.converged and len(r.maneuver_free) == 3
    return r


def test_convergence_shows_every_estimated_parameter_per_maneuver_ones_too(per_maneuver_case):
    """Issue 27, item 4: the initial states and biases get their panels (they were missing)."""
    r = per_maneuver_case
    fig = plot.convergence(r)
    panels = {ax.get_title(): ax for ax in fig.axes if ax.get_title()}
    assert sorted(panels) == sorted(r.correlation_names)  # each estimated parameter once, no fixed one
    for q in r.maneuver_free:  # every accepted iteration of every stage, as the history holds it
        y = np.concatenate([ln.get_ydata() for ln in panels[q].lines if ln.get_marker() == "o"])
        np.testing.assert_allclose(y, r.history.maneuver_params[q])
        assert y[-1] == pytest.approx(r.maneuver_params[q.split("[")[1][:-1]][q.split("[")[0]])
    # a reference for a per-maneuver parameter, plain (every maneuver) or qualified
    ref = plot.convergence(r, reference={"Ma": -8.0, "bias_alpha": 0.0, "x0_q": 0.001})
    top = ref.axes[0]
    assert sorted(t.get_text() for t in top.get_legend().get_texts()) == sorted(
        ["Ma"] + [q for q in r.maneuver_free if q.startswith("x0_q")])
    titles = [ax.get_title() for ax in ref.axes if ax.get_title()]
    assert len(titles) + len(top.get_legend().get_texts()) == len(r.correlation_names)
    assert all("(reference 0)" in t for t in titles if t.startswith("bias_alpha"))
    only = plot.convergence(r, params=[r.maneuver_free[0]])
    assert [ax.get_title() for ax in only.axes if ax.get_title()] == [r.maneuver_free[0]]


@pytest.mark.parametrize("reference", [None, H.STABLE_TRUTH, {"Za": -1.5}])
def test_stage_labels_clear_of_curves(case, reference):
    _, _, r, _ = case
    fig = plot.convergence(r, reference=reference)
    renderer = _drawn(fig)
    labels = [t for ax in fig.axes for t in ax.texts if t.get_text().strip().startswith("stage")]
    assert len(labels) == len(set(r.history.stage.tolist())) == 2
    boxes = [t.get_window_extent(renderer) for t in labels]
    assert not boxes[0].overlaps(boxes[1])
    lines = [ln for ax in fig.axes for ln in ax.lines]
    assert len(lines) > 10
    for box in boxes:
        for line in lines:
            assert not _points_inside(box, line), line


def test_vector_files(case, tmp_path):
    _, man, r, _ = case
    plot.residuals(r, man, path=tmp_path / "res.pdf")
    plot.convergence(r, path=tmp_path / "conv.svg")
    assert (tmp_path / "res.pdf").read_bytes().startswith(b"%PDF-")
    svg = (tmp_path / "conv.svg").read_bytes()
    assert svg.startswith(b"<?xml") and b"<svg" in svg[:2000]
    paths = plot.report(r, man, tmp_path / "rep", formats=("png", "pdf", "svg"))
    assert len(paths) == 3 * 4 and all(p.exists() for p in paths)
    magic = {".png": PNG, ".pdf": b"%PDF-", ".svg": b"<?xml"}
    for p in paths:
        assert p.read_bytes().startswith(magic[p.suffix])
    assert {p.stem for p in paths} == {"time_histories_stable_3211", "residuals_stable_3211", "convergence",
                                       "correlation"}
    with pytest.raises(ValueError, match="formats"):
        plot.report(r, man, tmp_path / "bad", formats=("png", "docx"))
    with pytest.raises(ValueError, match="formats"):
        plot.time_histories(r, man, path=tmp_path / "th.docx")
