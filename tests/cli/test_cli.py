"""The TOML-driven CLI end to end on simulated data, and its messages for broken configs."""

import errno
import functools
import json
import logging
import os
import re
import runpy
import signal
import subprocess
import sys
import tempfile
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

import ped_jax as pj
from ped_jax._cli import _cli
from ped_jax._cli._cli import run_config
import helpers as H

REPO = Path(__file__).resolve().parents[2]
NOISE = {"alpha": 2e-4, "q": 5e-4}
START = H.offsets(H.STABLE_TRUTH, {"Za": 40.0, "Zde": 30.0, "Ma": -30.0, "Mq": 50.0, "Mde": 20.0})


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    """A simulated 3211 record saved as CSV with a column map (headers unlike channel names)."""
    d = tmp_path_factory.mktemp("cli")
    man = H.with_noise(H.stable_maneuver(n=400), NOISE, seed=11)  # n as "not a model" below: one program
    rows = np.stack([man.time, man["de"], np.degrees(man["alpha"]), man["q"]], axis=1)
    np.savetxt(d / "flight.csv", rows, delimiter=",", header="TIME,ELEV,AOA_DEG,Q", comments="", fmt="%.17g")
    (d / "mymodel.py").write_text(textwrap.dedent("""
        import helpers

        def make(name="from a file"):
            m = helpers.stable_model()
            return m
    """))
    (d / "badmodel.py").write_text(textwrap.dedent("""
        def boom():
            raise RuntimeError("no wings")

        def typo():
            return len(3)  # a TypeError inside the factory, not a bad option
    """))
    return d


def _config(d: Path, body: str, name="run.toml") -> Path:
    p = d / name
    p.write_text(textwrap.dedent(body))
    return p


GOOD = """
    [model]
    function = "helpers:stable_model"

    [data]
    file = "flight.csv"
    loader = "csv"
    time = "t"
    inputs = ["de"]
    outputs = ["alpha", "q"]
    columns = {{ t = "TIME", de = "ELEV", alpha = "AOA_DEG", q = 4 }}
    units = {{ t = "s", de = "rad", alpha = "rad", q = "rad/s" }}
    scale = {{ alpha = 0.017453292519943295 }}
    t_end = {t_end}

    [parameters]
    Za = {Za}
    Zde = {{ start = {Zde}, bounds = [-1.0, 1.0] }}
    Ma = {Ma}
    Mq = {{ start = {Mq}, fixed = false }}
    Mde = {Mde}

    [estimation]
    schedule = [["decoupled", 3], ["coupled", 20]]
    method = "gauss-newton"
    covariance = "diagonal"

    [output]
    dir = "unused_out"
    reference = {{ Za = -1.5, Ma = -8.0 }}
"""


def test_end_to_end(data_dir, tmp_path, capsys, caplog):
    t_end = 4.98
    cfg = _config(data_dir, GOOD.format(t_end=t_end, **START))
    out = tmp_path / "out"
    with caplog.at_level(logging.INFO, logger="ped_jax"):
        rc = run_config(cfg, out=out)
    printed = capsys.readouterr()
    assert rc == 0, printed.err
    for name in ("result.json", "summary.txt", "time_histories_flight.png", "residuals_flight.png",
                 "compare_flight.png", "convergence.png", "correlation.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert (out / "convergence.png").read_bytes().startswith(b"\x89PNG")
    r = pj.EstimationResult.from_json(out / "result.json")
    assert r.converged and r.coupling == "coupled" and [s.coupling for s in r.stages] == ["decoupled", "coupled"]
    assert sum(e.shape[0] for e in r.residuals) == 250  # t_end = 4.98 s keeps samples 0..249
    for k, truth in H.STABLE_TRUTH.items():
        assert abs(r.params[k] - truth) < 4 * r.std[k] + 1e-3 * abs(truth), (k, r.params[k], r.std[k])
        assert r.start[k] == pytest.approx(START[k])
    summary = (out / "summary.txt").read_text()
    assert "status: converged" in summary and "CR std" in summary
    assert "status: converged" in printed.out and "wrote" in printed.out
    assert "iteration" in caplog.text and "decoupled" in caplog.text  # per-iteration progress
    assert "loaded Maneuver('flight'" in caplog.text


def test_model_from_a_file_and_fixed_parameter(data_dir, tmp_path, capsys):
    body = GOOD.format(t_end=5.98, **START).replace('"helpers:stable_model"', '"mymodel.py:make"')
    body = body.replace("Mde = {0}".format(START["Mde"]), "Mde = { fixed = true }")
    body = body.replace('[["decoupled", 3], ["coupled", 20]]', '"coupled"')
    body = body.replace('dir = "unused_out"', "plots = false")
    cfg = _config(data_dir, body, "file_model.toml")
    rc = run_config(cfg, out=tmp_path / "o2")
    assert rc == 0, capsys.readouterr().err
    r = json.loads((tmp_path / "o2" / "result.json").read_text())
    assert r["fixed"] == ["Mde"] and r["params"]["Mde"] == H.STABLE_TRUTH["Mde"]
    assert "Mde" not in r["std"]


BROKEN = [
    # (description, edit of the good config -> text, the key the message must name)
    ("invalid toml", lambda s: s + "\n[[[\n", "not valid TOML"),
    ("unknown section", lambda s: s + "\n[plots]\nx = 1\n", "config.plots: unknown key"),
    ("no model", lambda s: s.replace('[model]\nfunction = "helpers:stable_model"', ""), "model: missing"),
    ("bad module", lambda s: s.replace("helpers:stable_model", "no_such_mod:f"), "model.function: cannot import"),
    ("no function", lambda s: s.replace("helpers:stable_model", "helpers:nope"), "model.function: module 'helpers' has no function 'nope'"),
    ("not a model", lambda s: s.replace("helpers:stable_model", "helpers:stable_maneuver"),
     "model.function: helpers:stable_maneuver returned Maneuver, not a ped_jax.Model"),
    ("bad options", lambda s: s.replace('function = "helpers:stable_model"', 'function = "helpers:stable_model"\noptions = { wings = 2 }'),
     "model.options: helpers:stable_model does not accept these options"),
    ("no colon", lambda s: s.replace("helpers:stable_model", "helpers"), "model.function: expected 'module:function'"),
    ("missing file", lambda s: s.replace('"flight.csv"', '"nope.csv"'), "data.file:"),
    ("unset env", lambda s: s.replace('"flight.csv"', '"${PED_JAX_SURELY_UNSET_VAR}"'), "data.file: environment variable PED_JAX_SURELY_UNSET_VAR is not set"),
    ("missing channel", lambda s: s.replace('q = 4 }', 'q = "QQ" }'), "data: file"),
    ("data key typo", lambda s: s.replace("t_end", "t_ned"), "data.t_ned: unknown key"),
    ("bad loader", lambda s: s.replace('loader = "csv"', 'loader = "xls"'), "data.loader: 'xls' is not one of"),
    ("wrong type", lambda s: s.replace('inputs = ["de"]', 'inputs = "de"'), "data.inputs: expected an array"),
    ("unknown parameter", lambda s: s.replace("Ma = ", "Mx = "), "parameters.Mx: not a parameter"),
    ("start outside bounds", lambda s: s.replace("bounds = [-1.0, 1.0]", "bounds = [0.0, 1.0]"), "parameters.Zde:"),
    ("bad parameter key", lambda s: s.replace("fixed = false", "free = false"), "parameters.Mq.free: unknown key"),
    ("estimation typo", lambda s: s.replace('method = "gauss-newton"', 'methd = "gauss-newton"'), "estimation.methd: unknown key"),
    ("bad method", lambda s: s.replace('"gauss-newton"', '"newton"'), "estimation: method: 'newton'"),
    ("bad schedule", lambda s: s.replace('["coupled", 20]', '["coupled"]'), "estimation.schedule[1]: expected [coupling, iterations]"),
    ("bad coupling", lambda s: s.replace('["coupled", 20]', '["sideways", 20]'), "estimation: schedule[1]"),
    ("output typo", lambda s: s.replace('dir = "unused_out"', 'folder = "x"'), "output.folder: unknown key"),
    ("reference name", lambda s: s.replace("reference = { Za", "reference = { Zq"), "output.reference.Zq"),
    ("factory raises", lambda s: s.replace("helpers:stable_model", "badmodel.py:boom"),
     "model.function: badmodel.py:boom failed: RuntimeError: no wings"),
    ("factory TypeError", lambda s: s.replace("helpers:stable_model", "badmodel.py:typo"),
     "model.function: badmodel.py:typo failed: TypeError:"),
    ("rtol text", lambda s: s.replace('method = "gauss-newton"', 'method = "gauss-newton"\nrtol = "tight"'),
     "estimation.rtol: expected"),
    ("max_iterations float", lambda s: s.replace('method = "gauss-newton"', 'method = "gauss-newton"\nmax_iterations = 2.5'),
     "estimation.max_iterations: expected an integer"),
]


@pytest.mark.parametrize("what,edit,key", BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_config_names_the_key(data_dir, capsys, what, edit, key):
    cfg = _config(data_dir, edit(textwrap.dedent(GOOD.format(t_end=5.98, **START))), "broken.toml")
    rc = run_config(cfg, out=data_dir / "never")
    err = capsys.readouterr().err
    assert rc == 2
    assert key in err, err
    assert "Traceback" not in err and err.startswith("ped_jax: error in")
    assert not (data_dir / "never").exists()


def test_missing_config_file(tmp_path, capsys):
    assert run_config(tmp_path / "none.toml") == 2
    assert "config: file" in capsys.readouterr().err


def test_python_m_ped_jax_exits_nonzero_without_traceback(data_dir, capsys, monkeypatch):
    """``python -m ped_jax``'s own code (its ``__main__`` block), run in this process: no second
    ``import jax`` to pay; an exception escaping it would fail here instead of printing a traceback."""
    cfg = _config(data_dir, GOOD.format(t_end=5.98, **START).replace("t_end", "t_emd"), "cli_broken.toml")
    monkeypatch.setattr(sys, "argv", ["python -m ped_jax", "estimate", str(cfg)])
    handler = signal.getsignal(signal.SIGINT)
    try:
        with warnings.catch_warnings(), pytest.raises(SystemExit) as exited:
            warnings.simplefilter("ignore", RuntimeWarning)  # ped_jax.__main__ imported already (test_campaign)
            runpy.run_module("ped_jax", run_name="__main__")
    finally:
        signal.signal(signal.SIGINT, handler)  # the command line leaves Ctrl-C ignored for its exit
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert "data.t_emd: unknown key" in err and "Traceback" not in err


def test_shipped_hfb320_config_parses(monkeypatch, tmp_path):
    """The example config is complete (the estimation itself runs in test_hfb320.py)."""
    from ped_jax._cli import _cli

    rec = tmp_path / "fake.asc"
    t = 0.1 * np.arange(601)
    cols = np.zeros((601, 20))
    cols[:, 0] = t
    cols[:, 4] = 106.0
    cols[:, 3] = 11600.0
    np.savetxt(rec, cols, fmt="%.5f")
    monkeypatch.setenv("PED_JAX_HFB320", str(rec))
    model, maneuvers, opts, out = _cli.prepare(REPO / "examples" / "hfb320.toml")
    assert model.states == ("V", "alpha", "theta", "q") and len(model.parameters) == 11
    assert model.parameters["Cmq"].bounds == (-200.0, 0.0)
    (m,) = maneuvers
    assert m.n_samples == 601 and m.initial_state["V"] == 106.023 and m.units["q"] == "rad/s"
    assert opts["schedule"] == [("decoupled", 4), ("coupled", 30)]
    assert out["dir"] == "hfb320_results"


def test_python_m_ped_jax_shows_progress(data_dir, tmp_path):
    cfg = _quick(data_dir, "cli_ok.toml")  # test_end_to_end's program: the compile cache has it
    proc = subprocess.run([sys.executable, "-m", "ped_jax", "estimate", str(cfg), "--out", str(tmp_path / "o")],
                          cwd=REPO, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests")]),
                               "JAX_PLATFORMS": "cpu"})
    assert proc.returncode == 0, proc.stderr
    assert "coupled        iteration  1  cost" in proc.stdout and "det R" in proc.stdout
    assert "status: converged" in proc.stdout
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["result.json", "summary.txt"]


# -- the output folder: checked first, written atomically, a finished estimation never lost ----------
def _quick(d: Path, name: str) -> Path:
    """test_end_to_end's estimation (its compiled program) without plots."""
    body = GOOD.format(t_end=4.98, **START)
    return _config(d, body.replace('dir = "unused_out"', "plots = false"), name)


@functools.wraps(pj.estimate)  # the config check reads estimate's signature
def _refuse_to_estimate(*args, **kwargs):
    raise AssertionError("estimated although the output folder is unusable")


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_unusable_output_folder_is_refused_before_estimating(data_dir, tmp_path, capsys, monkeypatch):
    cfg = _quick(data_dir, "quick_refused.toml")
    monkeypatch.setattr(_cli, "estimate", _refuse_to_estimate)
    a_file = tmp_path / "taken.txt"
    a_file.write_text("not a folder")
    for out, problem in [(a_file, "is a file, not a folder"), (a_file / "sub", "is a file")]:
        assert run_config(cfg, out=out) == 2
        err = _one_error_line(capsys)
        assert "--out: " in err and repr(str(out)) in err and problem in err, err
    monkeypatch.setattr(os, "access", lambda *a, **k: False)  # unwritable (the tests may run as root)
    assert run_config(cfg, out=tmp_path / "new" / "deeper") == 2
    assert "cannot create folder" in _one_error_line(capsys)
    assert run_config(cfg, out=tmp_path) == 2
    assert "is not writable" in _one_error_line(capsys)
    assert not (tmp_path / "new").exists() and a_file.read_text() == "not a folder"


def test_earlier_result_is_refused_unless_force(data_dir, tmp_path, capsys, monkeypatch):
    cfg = _quick(data_dir, "quick_force.toml")
    out = tmp_path / "o"
    out.mkdir()
    (out / "result.json").write_text("{an earlier run}")
    with monkeypatch.context() as m:
        m.setattr(_cli, "estimate", _refuse_to_estimate)
        assert run_config(cfg, out=out) == 2
    err = _one_error_line(capsys)
    assert "already holds result.json of an earlier run; pass --force" in err
    assert (out / "result.json").read_text() == "{an earlier run}"
    assert run_config(cfg, out=out, force=True) == 0, capsys.readouterr().err
    assert pj.EstimationResult.from_json(out / "result.json").converged
    assert sorted(p.name for p in out.iterdir()) == ["result.json", "summary.txt"]  # no temporary files


def test_a_failed_write_keeps_the_estimation(data_dir, tmp_path, capsys, monkeypatch):
    cfg = _quick(data_dir, "quick_full.toml")

    def disk_full(path, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(_cli._io, "write_atomic", disk_full)
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    assert run_config(cfg, out=tmp_path / "o") == 3
    err = capsys.readouterr().err
    saved = re.search(r"cannot write into .*No space left on device.*; the result is saved in (\S+)", err)
    assert saved, err
    assert pj.EstimationResult.from_json(saved.group(1)).converged
    assert not (tmp_path / "o" / "result.json").exists()


def test_the_result_is_printed_when_no_file_can_be_written(tmp_path, capsys, monkeypatch):
    def no_temp(*a, **k):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(tempfile, "mkstemp", no_temp)
    _cli._rescue('{"format": "x"}', tmp_path, OSError(errno.ENOSPC, "No space left on device"))
    printed = capsys.readouterr()
    assert printed.out.strip() == '{"format": "x"}'
    assert "nor into a temporary file; the result JSON follows on stdout" in printed.err


def test_sigint_during_estimation_leaves_no_partial_result(data_dir, tmp_path):
    """Ctrl-C during the estimation: exit status 130, nothing written.  A second Ctrl-C while the
    interpreter runs its exit handlers (JAX's clean_up; here also a slow one of the model's, so that
    it lands there every time) is ignored: no traceback."""
    body = GOOD.format(t_end=4.98, **START).replace('dir = "unused_out"', "plots = true")
    cfg = _config(data_dir, body.replace("helpers:stable_model", "helpers:stable_model_slow_exit"), "sigint.toml")
    out, flag = tmp_path / "o", tmp_path / "exit.flag"
    proc = subprocess.Popen([sys.executable, "-m", "ped_jax", "estimate", str(cfg), "--out", str(out)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests")]),
                                 "JAX_PLATFORMS": "cpu", "PYTHONUNBUFFERED": "1",
                                 "PED_JAX_TEST_EXIT_FLAG": str(flag)})
    for line in proc.stdout:  # logged just before the estimation starts
        if re.match(r"model .*: \d+ parameters", line):
            break
    proc.send_signal(signal.SIGINT)
    _, err = H.second_ctrl_c(proc, flag, [])
    assert "exit handlers running" in err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    if (out / "result.json").exists():  # the signal came too late: then the files are complete
        assert pj.EstimationResult.from_json(out / "result.json").iterations > 0
    else:
        assert proc.returncode == 130 and "interrupted; nothing written" in err, (proc.returncode, err)
    leftovers = [p.name for p in out.iterdir() if p.name.startswith(".")] if out.exists() else []
    assert not leftovers


# -- plot options of [output]: degrees and file formats ------------------------------------------------
def _with_output(d: Path, name: str, lines: str, plots: bool = True) -> Path:
    """test_end_to_end's estimation with extra ``[output]`` lines."""
    body = GOOD.format(t_end=4.98, **START)
    return _config(d, body.replace('dir = "unused_out"', f"plots = {str(plots).lower()}\n    {lines}"), name)


def test_output_degrees_and_formats_reach_the_plots(data_dir, tmp_path, capsys, monkeypatch):
    cfg = _with_output(data_dir, "formats.toml", 'degrees = true\n    formats = ["png", "PDF"]')
    asked = []

    def spy(*args, **kwargs):
        asked.append(kwargs)
        return report(*args, **kwargs)

    from ped_jax import plot

    report = plot.report
    monkeypatch.setattr(plot, "report", spy)
    out = tmp_path / "o"
    assert run_config(cfg, out=out) == 0, capsys.readouterr().err
    assert asked[0]["degrees"] is True and asked[0]["formats"] == ("png", "pdf")
    stems = ("time_histories_flight", "residuals_flight", "compare_flight", "convergence", "correlation")
    for stem in stems:
        assert (out / f"{stem}.png").read_bytes().startswith(b"\x89PNG"), stem
        assert (out / f"{stem}.pdf").read_bytes().startswith(b"%PDF-"), stem
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["result.json", "summary.txt", *(f"{s}.{f}" for s in stems for f in ("png", "pdf"))])


BAD_OUTPUT = [
    ("jpg", 'formats = ["jpg"]', "output.formats: 'jpg' is not one of ['png', 'pdf', 'svg']"),
    ("no format", "formats = []", "output.formats: expected one or more of"),
    ("format string", 'formats = "pdf"', "output.formats: expected an array"),
    ("degrees number", "degrees = 3", "output.degrees: expected true/false or an array, got 3"),
    ("degrees numbers", "degrees = [1, 2]", "output.degrees: expected true/false or an array of channel names"),
    ("degrees unknown", 'degrees = ["alpha", "beta"]', "output.degrees: maneuver 'flight': ['beta'] not among"),
]


@pytest.mark.parametrize("what,line,message", BAD_OUTPUT, ids=[b[0] for b in BAD_OUTPUT])
def test_bad_plot_option_names_the_key_without_estimating(data_dir, tmp_path, capsys, monkeypatch,
                                                          what, line, message):
    cfg = _with_output(data_dir, "bad_output.toml", line, plots=False)  # refused even without plots
    monkeypatch.setattr(_cli, "estimate", _refuse_to_estimate)
    assert run_config(cfg, out=tmp_path / "never") == 2
    err = _one_error_line(capsys)
    assert err.startswith("ped_jax: error in") and message in err, err
    assert not (tmp_path / "never").exists()


# -- the filter error method: estimator = "filter-error" in [estimation] -------------------------------
FEM_ESTIMATION = """[estimation]
    estimator = "filter-error"
    process_noise = { q = 0.002 }
    max_iterations = 30"""


def _fem_config(d: Path, name: str, estimation: str = FEM_ESTIMATION, plots: bool = True) -> Path:
    """The short run with a filter-error [estimation] section."""
    body = GOOD.format(t_end=2.98, **START)
    head, _, rest = body.partition("[estimation]")
    body = head + textwrap.dedent(estimation) + "\n\n" + rest[rest.index("[output]"):]
    return _config(d, body.replace('dir = "unused_out"', f"plots = {str(plots).lower()}"), name)


def test_filter_error_method_end_to_end(data_dir, tmp_path, capsys, monkeypatch, caplog):
    cfg = _fem_config(data_dir, "fem.toml")
    monkeypatch.setattr(_cli, "estimate", _refuse_to_estimate)  # the output error method is not run
    out = tmp_path / "o"
    with caplog.at_level(logging.INFO, logger="ped_jax"):
        rc = run_config(cfg, out=out)
    printed = capsys.readouterr()
    assert rc == 0, printed.err
    r = pj.EstimationResult.from_json(out / "result.json")
    assert r.converged and r.coupling == "filter error" and "F_q" in r.free
    assert r.filter is not None and r.filter.process_noise == ("q",) and r.filter.spectral_radius[0] < 1.0
    assert r.start["F_q"] == pytest.approx(0.002) and sum(e.shape[0] for e in r.residuals) == 150
    for k, truth in H.STABLE_TRUTH.items():
        assert abs(r.params[k] - truth) < 4 * r.std[k] + 1e-3 * abs(truth), (k, r.params[k], r.std[k])
    summary = (out / "summary.txt").read_text()
    assert "method: filter error" in summary and "innovations: " in summary and "Kalman filter" in summary
    assert summary.strip() == r.summary()
    assert re.search(r"filter error +iteration +1 +cost", caplog.text), caplog.text  # per-iteration progress
    assert f"converged after {r.iterations} iterations (filter error method)" in caplog.text
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["result.json", "summary.txt", "time_histories_flight.png", "residuals_flight.png", "compare_flight.png",
         "convergence.png", "correlation.png"])


def test_filter_error_options_reach_estimate_fem(data_dir, tmp_path, capsys, monkeypatch):
    asked = []

    @functools.wraps(pj.estimate_fem)
    def spy(model, maneuvers, **kwargs):
        asked.append(kwargs)
        raise ValueError("stop here")

    monkeypatch.setattr(_cli, "estimate_fem", spy)
    est = """[estimation]
    estimator = "filter-error"
    process_noise = "q"
    method = "gn"
    rtol = 1e-8
    integrator = "rk2"
    max_iterations = 7"""
    assert run_config(_fem_config(data_dir, "fem_spy.toml", est, plots=False), out=tmp_path / "o") == 2
    assert "estimation: stop here" in capsys.readouterr().err
    assert asked == [{"process_noise": ["q"], "method": "gn", "rtol": 1e-8, "integrator": "rk2",
                      "max_iterations": 7}]


def _fem_edit(old: str, new: str):
    return lambda est: est.replace(old, new)


BAD_FEM = [
    ("schedule", _fem_edit("max_iterations = 30", 'schedule = "coupled"'),
     'estimation.schedule: only for estimator = "output-error", not with estimator = "filter-error"'),
    ("covariance", _fem_edit("max_iterations = 30", 'covariance = "full"'), "estimation.covariance: only for"),
    ("noise without fem", _fem_edit('estimator = "filter-error"', ""),
     'estimation.process_noise: only for estimator = "filter-error"'),
    ("estimator", _fem_edit('"filter-error"', '"kalman"'),
     "estimation.estimator: 'kalman' is not one of ['output-error', 'filter-error']"),
    ("method as estimator", _fem_edit('estimator = "filter-error"', 'method = "filter-error"'),
     "estimation.method: 'filter-error' is an estimator: write estimator = \"filter-error\""),
    ("unknown key", _fem_edit("max_iterations", "max_iteration"), "estimation.max_iteration: unknown key"),
    ("state", _fem_edit("{ q = 0.002 }", '["q", "beta"]'), "estimation.process_noise: 'beta' is not a state"),
    ("zero start", _fem_edit("0.002", "0.0"), "estimation.process_noise.q: the start value of F must be > 0"),
    ("text start", _fem_edit("0.002", '"big"'), "estimation.process_noise.q: expected an integer or a number"),
    ("number", _fem_edit("{ q = 0.002 }", "3"), "estimation.process_noise: expected an array or a table"),
    ("not names", _fem_edit("{ q = 0.002 }", "[1]"), "estimation.process_noise: expected state names"),
    ("iterations", _fem_edit("30", "2.5"), "estimation.max_iterations: expected an integer"),
]


@pytest.mark.parametrize("what,edit,message", BAD_FEM, ids=[b[0] for b in BAD_FEM])
def test_bad_filter_error_option_names_the_key_without_estimating(data_dir, tmp_path, capsys, monkeypatch,
                                                                 what, edit, message):
    monkeypatch.setattr(_cli, "estimate", _refuse_to_estimate)
    monkeypatch.setattr(_cli, "estimate_fem", functools.wraps(pj.estimate_fem)(_refuse_to_estimate))
    cfg = _fem_config(data_dir, "bad_fem.toml", edit(FEM_ESTIMATION), plots=False)
    assert run_config(cfg, out=tmp_path / "never") == 2
    err = _one_error_line(capsys)
    assert err.startswith("ped_jax: error in") and message in err, err
    assert not (tmp_path / "never").exists()


def test_process_noise_start_in_parameters_points_to_its_key(data_dir, tmp_path, capsys):
    cfg = _fem_config(data_dir, "fem_param.toml", plots=False)
    cfg.write_text(cfg.read_text().replace("Mde = ", "F_q = 0.01\nMde = "))
    assert run_config(cfg, out=tmp_path / "never") == 2
    err = _one_error_line(capsys)
    assert "parameters.F_q: not a parameter" in err and "estimation.process_noise = { q = ... }" in err, err


def test_a_campaign_refuses_the_filter_error_method(data_dir, tmp_path):
    cfg = {"model": {"function": "helpers:stable_model"},
           "data": {"inputs": ["de"], "outputs": ["alpha", "q"], "loader": "csv", "time": "t",
                    "columns": {"t": "TIME", "de": "ELEV", "alpha": "AOA_DEG", "q": 4}},
           "estimation": {"estimator": "filter-error"},
           "campaign": {"records": str(data_dir / "flight.csv")}}
    with pytest.raises(ValueError, match="estimation.estimator: \"filter-error\" is for `ped_jax estimate` only"):
        pj.run_campaign(cfg, tmp_path / "c")
    assert not (tmp_path / "c").exists()
