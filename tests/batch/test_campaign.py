"""Campaigns: many simulated maneuvers at several flight conditions, interrupted and resumed, with table and plots."""

import csv
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import ped_jax as pj
from ped_jax._batch import _records as cio
from ped_jax.__main__ import main
from ped_jax._batch._config import load
import helpers as H

DT, N, N_SHORT = 0.02, 150, 120
NOISE = {"alpha": 2e-4, "q": 5e-4}
MACHS = (0.4, 0.5, 0.6, 0.7, 0.8)
BATCH = 4


def truth(mach: float) -> dict:
    """The short period's derivatives, varying with Mach (STABLE_TRUTH at Mach 0.6)."""
    d = mach - 0.6
    return {"Za": -1.5 - 1.0 * d, "Zde": -0.2, "Ma": -8.0 - 12.0 * d, "Mq": -2.5 - 2.0 * d, "Mde": -10.0 - 5.0 * d}


def short_period(p: dict, t: np.ndarray, de: np.ndarray) -> np.ndarray:
    """alpha, q of helpers.stable_model with parameters ``p`` from rest: RK4 in NumPy, the input
    linear between samples (as pj.simulate takes it; no program to compile for the data)."""
    F, G = np.array([[p["Za"], 1.0], [p["Ma"], p["Mq"]]]), np.array([p["Zde"], p["Mde"]])
    x = np.zeros((len(t), 2))
    for k in range(len(t) - 1):
        h, u0, u1 = t[k + 1] - t[k], de[k], de[k + 1]
        k1 = F @ x[k] + G * u0
        k2 = F @ (x[k] + 0.5 * h * k1) + G * (0.5 * (u0 + u1))
        k3 = F @ (x[k] + 0.5 * h * k2) + G * (0.5 * (u0 + u1))
        k4 = F @ (x[k] + h * k3) + G * u1
        x[k + 1] = x[k] + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def record(mach: float, seed: int, n: int = N) -> pj.Maneuver:
    t = np.arange(n) * DT
    de = H.multistep_3211(t, t_start=0.2, unit=0.3, amplitude=0.02)
    x = short_period(truth(mach), t, de)
    clean = pj.Maneuver(t, {"de": de}, {"alpha": x[:, 0], "q": x[:, 1]})
    return H.with_noise(clean, NOISE, seed)


CONFIG = """
    [model]
    function = "helpers:stable_model"

    [estimation]
    schedule = [["decoupled", 3], ["coupled", 12]]
    rtol = {rtol}

    [data]
    inputs = ["de"]
    outputs = ["alpha", "q"]

    [campaign]
    table = "{table}"
    batch_size = {batch}
    plot_against = {against}
    {extra}
"""


def write_config(d: Path, name="campaign.toml", table="conditions.csv", rtol=1e-6, batch=BATCH,
                 against='["mach", "alpha", "altitude"]', extra="") -> Path:
    p = d / name
    p.write_text(textwrap.dedent(CONFIG.format(table=table, rtol=rtol, batch=batch, against=against, extra=extra)))
    return p


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """22 records: 15 at 5 Mach numbers, a dead sensor (it diverges), 5 shorter ones and an unreadable file.

    Group sizes are chosen so that the straight, the resumed and the CLI runs share their compiled programs.
    """
    d = tmp_path_factory.mktemp("campaign")
    (d / "flights").mkdir()
    rows = []
    for k in range(15):
        mach = MACHS[k // 3]
        pj.save_csv(record(mach, seed=k), d / "flights" / f"m{k:02d}.csv")
        rows.append((f"flights/m{k:02d}.csv", mach, 2.0 + 2.0 * (k % 3), 3000.0 + 500.0 * k))
    rng = np.random.default_rng(7)
    dead = record(0.65, seed=50).with_outputs({"alpha": 1e-7 * rng.standard_normal(N),
                                               "q": 1e-7 * rng.standard_normal(N)})
    pj.save_csv(dead, d / "flights" / "dead.csv")  # sensors dead: the simulation runs away from them
    rows.append(("flights/dead.csv", 0.65, 4.0, 4000.0))
    for k in range(5):
        mach = 0.45 + 0.1 * k
        pj.save_csv(record(mach, seed=100 + k, n=N_SHORT), d / "flights" / f"s{k}.csv")
        rows.append((f"flights/s{k}.csv", mach, 5.0, 6000.0))
    (d / "flights" / "broken.csv").write_text("t,de,alpha,q\n0.0,0.0,0.0,0.0\n0.02,0.0,n/a,0.0\n")
    rows.append(("flights/broken.csv", 0.85, 3.0, 5000.0))
    with open(d / "conditions.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["file", "mach", "alpha [deg]", "altitude [m]"])
        w.writerows(rows)
    cfg = write_config(d)
    straight = pj.run_campaign(cfg, d / "straight")
    return d, cfg, straight


SHORT = [f"s{k}" for k in range(5)]
GOOD = [f"m{k:02d}" for k in range(15)] + SHORT
ESTIMATED = [f"m{k:02d}" for k in range(15)] + ["dead"] + SHORT
ROWS = ESTIMATED + ["broken"]


def test_straight_campaign_table_estimates_and_files(campaign):
    d, _, res = campaign
    assert [r.name for r in res.rows] == ROWS
    assert res.resumed == () and sorted(res.estimated) == sorted(ESTIMATED)
    by = {r.name: r for r in res.rows}
    assert all(by[n].status == "converged" for n in GOOD), [(n, by[n].status) for n in GOOD]
    assert by["dead"].status == "diverged" and by["dead"].failed and "dead" in by["dead"].message
    assert by["broken"].status == "error" and by["broken"].result is None and "line 3" in by["broken"].message
    assert res.parameters == ("Za", "Zde", "Ma", "Mq", "Mde") and res.units == {"alpha": "deg", "altitude": "m"}
    for n in GOOD:  # each maneuver estimated against its own (Mach-dependent) truth
        r, true = by[n].result, truth(by[n].conditions["mach"])
        assert r.maneuvers == (n,) and r.residuals[0].shape[0] == (N_SHORT if n in SHORT else N)
        for p, v in true.items():
            assert abs(r.params[p] - v) < 4.5 * r.std[p], (n, p, r.params[p], v, r.std[p])
    mach = np.array([by[n].conditions["mach"] for n in GOOD])
    slope = np.polyfit(mach, [by[n].result.params["Ma"] for n in GOOD], 1)[0]
    assert slope == pytest.approx(-12.0, rel=0.1)  # the campaign sees Ma fall with Mach
    out = d / "straight"
    assert sorted(p.stem for p in (out / "results").glob("*.json")) == sorted(ESTIMATED)
    assert not list(out.rglob("*.part"))
    table = list(csv.DictReader((out / "campaign.csv").read_text().splitlines()))
    assert [t["name"] for t in table] == ROWS
    assert float(table[0]["Ma"]) == by["m00"].result.params["Ma"]
    assert float(table[0]["Ma_std"]) == by["m00"].result.std["Ma"]
    assert table[0]["alpha [deg]"] == "2.0" and table[-1]["status"] == "error" and table[-1]["Ma"] == ""
    assert table[15]["status"] == "diverged" and table[15]["Ma"] == ""  # no estimates where every stage diverged
    md = (out / "campaign.md").read_text().splitlines()
    assert md[0].startswith("| record | mach | alpha [deg] | altitude [m] | status | Za | CR std Za")
    assert [line.split(" | ")[0][2:] for line in md[2:2 + len(ROWS)]] == ROWS
    for x in ("mach", "alpha", "altitude"):
        assert (out / f"campaign_{x}.png").read_bytes().startswith(b"\x89PNG")
    assert json.loads((out / "campaign.json").read_text())["fingerprint"]


def test_interrupted_campaign_resumes_where_it_stopped(campaign):
    d, _, straight = campaign
    cfg = write_config(d, "no_plots.toml", extra="plots = false")  # the same configuration: plots are not in it
    out, first, k = d / "interrupted", [], 6

    def stop_after_k(row):
        first.append(row.name)
        if len(first) == k:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        pj.run_campaign(cfg, out, on_result=stop_after_k)
    assert sorted(p.stem for p in (out / "results").glob("*.json")) == sorted(first)
    assert not list(out.rglob("*.part")) and not (out / "campaign.csv").exists()

    again = []
    res = pj.run_campaign(cfg, out, on_result=lambda row: again.append(row.name))
    assert sorted(again) == sorted(set(ESTIMATED) - set(first))  # only the unfinished ones
    assert list(res.estimated) == again and sorted(res.resumed) == sorted(first)
    assert [r.name for r in res.rows] == [r.name for r in straight.rows]
    for a, b in zip(res.rows, straight.rows):
        assert a.status == b.status and a.conditions == b.conditions
        if a.result is not None:
            for field in ("params", "std", "std_corrected"):
                x, y = getattr(a.result, field), getattr(b.result, field)
                np.testing.assert_allclose([x[p] for p in y], list(y.values()), rtol=1e-12, atol=0, err_msg=a.name)
    tables = [list(csv.reader((o / "campaign.csv").read_text().splitlines())) for o in (out, d / "straight")]
    assert [len(t) for t in tables] == [len(ROWS) + 1] * 2 and tables[0][0] == tables[1][0]
    for a, b in zip(*tables):
        for u, v in zip(a, b):
            assert u == v or float(u) == pytest.approx(float(v), rel=1e-12, abs=0), (a[0], u, v)


def test_a_different_configuration_is_refused_unless_forced(campaign, tmp_path):
    d, _, _ = campaign
    out = tmp_path / "copy"
    shutil.copytree(d / "straight", out)
    changed = write_config(d, "changed.toml", rtol=1e-7, extra="plots = false")
    before = {p.name: p.read_bytes() for p in (out / "results").iterdir()}
    with pytest.raises(ValueError, match=r"out_dir: .*different configuration \(\[estimation\] differs\).*--force"):
        pj.run_campaign(changed, out)
    assert {p.name: p.read_bytes() for p in (out / "results").iterdir()} == before
    res = pj.run_campaign(changed, out, force=True, progress=False)
    assert res.resumed == () and sorted(res.estimated) == sorted(ESTIMATED)
    assert pj.run_campaign(changed, out).estimated == ()  # now the folder is the changed campaign's


def test_plot_marks_failed_maneuvers_and_draws_cr_error_bars(campaign):
    _, _, res = campaign
    fig = res.plot("mach", error_bars=1.0)
    axes = [ax for ax in fig.axes if ax.get_visible() and ax.get_title()]
    assert [ax.get_title() for ax in axes] == list(res.parameters)
    ma = axes[res.parameters.index("Ma")]
    failed = [ln for ln in ma.lines if ln.get_label().startswith("failed")]
    assert len(failed) == 1 and failed[0].get_marker() == "x"
    assert sorted(failed[0].get_xdata()) == [0.65, 0.85]  # dead and broken, at their Mach numbers
    assert list(failed[0].get_ydata()) == [0.0, 0.0]  # on the axis' bottom edge (axes coordinates)
    bars = ma.containers[0]  # the converged maneuvers: estimate ± 1 CR std
    seg = bars.lines[2][0].get_segments()[0]
    r0 = res.row("m00").result
    assert seg[0][0] == 0.4 and (seg[1][1] - seg[0][1]) / 2 == pytest.approx(r0.std["Ma"], rel=1e-9)
    assert (seg[1][1] + seg[0][1]) / 2 == pytest.approx(r0.params["Ma"], rel=1e-12)
    with pytest.raises(ValueError, match="x: 'weight' is not a condition"):
        res.plot("weight")


def test_command_line_end_to_end_with_resume_and_stale_refusal(campaign, capsys):
    d, _, _ = campaign
    with open(d / "small.csv", "w") as f:
        f.write("file,mach\n" + "".join(f"flights/s{k}.csv,{0.45 + 0.1 * k}\n" for k in range(5)))
    cfg = write_config(d, "small.toml", table="small.csv", against='["mach"]', extra="pdf = true")
    out = d / "cli"
    assert main(["campaign", str(cfg), "--out", str(out)]) == 0
    printed = capsys.readouterr()
    assert "campaign: 5 maneuvers: 5 converged (5 estimated now, 0 finished earlier)" in printed.out
    assert "ETA" in printed.err and "5/5" in printed.err
    assert (out / "campaign_mach.pdf").read_bytes().startswith(b"%PDF")
    assert main(["campaign", str(cfg), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr()
    assert "(0 estimated now, 5 finished earlier)" in printed.out and printed.err == ""
    changed = write_config(d, "small2.toml", table="small.csv", against='["mach"]', extra="plots = false")
    changed.write_text(changed.read_text().replace('["coupled", 12]', '["coupled", 11]'))
    assert main(["campaign", str(changed), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--out:" in err and "different configuration ([estimation] differs)" in err and "Traceback" not in err
    assert main(["campaign", str(changed), "--out", str(out), "--quiet", "--force"]) == 0


def _base(d: Path) -> dict:
    return {"model": {"function": "helpers:stable_model"}, "data": {"inputs": ["de"], "outputs": ["alpha", "q"]},
            "campaign": {"table": str(d / "conditions.csv")}}


BROKEN = [
    (lambda c: c.pop("campaign"), "campaign: missing"),
    (lambda c: c["campaign"].update(records="flights/*.csv"), "campaign.records: give either"),
    (lambda c: c["campaign"].update(table="nowhere.csv"), "campaign.table: file .* not found"),
    (lambda c: c["campaign"].pop("table") and c["campaign"].update(records="none/*.csv"),
     "campaign.records: no file matches"),
    (lambda c: c["campaign"].update(batch_size=0), "campaign.batch_size: must be >= 1"),
    (lambda c: c["campaign"].update(plot_against=["weight"]), r"campaign.plot_against\[0\]: 'weight'"),
    (lambda c: c["campaign"].update(std="robust"), "campaign.std: 'robust'"),
    (lambda c: c["campaign"].update(colour="red"), "campaign.colour: unknown key"),
    (lambda c: c["data"].update(file="x.csv"), "data.file: a campaign takes its files"),
    (lambda c: c["data"].pop("outputs"), "data.outputs: missing"),
    (lambda c: c.update(estimation={"R_per_maneuver": True}), "estimation.R_per_maneuver"),
    (lambda c: c.update(estimation={"max_iterations": "many"}), "estimation.max_iterations: expected"),
    (lambda c: c.update(output={"dir": "x"}), "config.output: unknown key"),
]


@pytest.mark.parametrize("edit, message", BROKEN, ids=[m.split(":")[0] + str(k) for k, (_, m) in enumerate(BROKEN)])
def test_a_broken_configuration_names_the_key(campaign, tmp_path, edit, message):
    d, _, _ = campaign
    cfg = _base(d)
    edit(cfg)
    with pytest.raises(ValueError, match=message):
        pj.run_campaign(cfg, tmp_path / "out", base=d)
    assert not (tmp_path / "out").exists()


def test_an_option_every_record_rejects_is_a_configuration_error(campaign, tmp_path):
    d, _, _ = campaign
    cfg = _base(d)
    cfg["estimation"] = {"method": "newton"}
    with pytest.raises(ValueError, match="estimation: method: 'newton' is not one of"):
        pj.run_campaign(cfg, tmp_path / "out", base=d)
    assert not (tmp_path / "out" / "campaign.json").exists()  # the fixed configuration is not refused later


PLANE = """
import ped_jax as pj

def model():
    return pj.LinearModel(("alpha", "q"), ("de",), ("alpha", "q"), {"Za": -1.5, "Ma": -8.0, "Mq": -2.5, "Mde": -10.0},
                          F=[["Za", ONE], ["Ma", "Mq"]], G=[[0.0], ["Mde"]])
"""


def test_an_edited_model_function_is_a_different_configuration(tmp_path):
    (tmp_path / "plane.py").write_text(PLANE.replace("ONE", "1.0"))
    (tmp_path / "table.csv").write_text("file\nnot_flown.csv\n")
    cfg = {"model": {"function": "plane.py:model"}, "data": {"inputs": ["de"], "outputs": ["alpha", "q"]},
           "campaign": {"table": "table.csv"}}
    res = pj.run_campaign(cfg, tmp_path / "out", base=tmp_path)  # nothing to estimate: the file is missing
    assert [(r.status, r.failed) for r in res.rows] == [("error", True)] and "not found" in res.rows[0].message
    assert (tmp_path / "out" / "campaign_record.png").is_file()
    cfg["campaign"]["plots"] = False  # not in the configuration's fingerprint
    writes, sys.dont_write_bytecode = sys.dont_write_bytecode, False  # as Python's default is
    try:
        pj.run_campaign(cfg, tmp_path / "out", base=tmp_path)  # the same configuration: accepted
        # edited within the second, to the same size: the bytecode cached above looks current
        plane, stat = tmp_path / "plane.py", (tmp_path / "plane.py").stat()
        plane.write_text(PLANE.replace("ONE", "0.9"))
        os.utime(plane, ns=(stat.st_atime_ns, stat.st_mtime_ns))
        with pytest.raises(ValueError, match=r"different configuration \(the model as built differs\)"):
            pj.run_campaign(cfg, tmp_path / "out", base=tmp_path)
    finally:
        sys.dont_write_bytecode = writes


# -- a record replaced after its result was written ---------------------------------------------------
def _short_campaign(d: Path, tmp: Path, names=("s0", "s1"), model="helpers:stable_model") -> Path:
    """A campaign of copies of the fixture's short records (their programs are compiled already), no plots."""
    (tmp / "flights").mkdir(exist_ok=True)
    for n in names:
        shutil.copy(d / "flights" / f"{n}.csv", tmp / "flights" / f"{n}.csv")
    (tmp / "table.csv").write_text("file,mach\n" + "".join(f"flights/{n}.csv,{0.45 + 0.1 * int(n[1:])}\n"
                                                         for n in names))
    cfg = write_config(tmp, table="table.csv", against='["mach"]', extra="plots = false")
    cfg.write_text(cfg.read_text().replace("helpers:stable_model", model))
    return cfg


def test_a_record_replaced_after_its_result_is_estimated_again(campaign, tmp_path, capsys):
    d, _, straight = campaign
    cfg, out = _short_campaign(d, tmp_path), tmp_path / "out"
    run = ["campaign", str(cfg), "--out", str(out), "--quiet"]
    assert main(run) == 0
    old = pj.EstimationResult.from_json(out / "results" / "s1.json")
    capsys.readouterr()
    shutil.copy(d / "flights" / "s3.csv", tmp_path / "flights" / "s1.csv")  # another flight's data under s1's name
    assert main(run) == 0
    printed = capsys.readouterr().out
    assert "s1: record changed since its result; re-estimated" in printed, printed
    assert "(1 estimated now, 1 finished earlier)" in printed and "s0:" not in printed
    new, s3 = pj.EstimationResult.from_json(out / "results" / "s1.json"), straight.row("s3").result
    assert new.maneuvers == ("s1",) and new.params["Ma"] != old.params["Ma"]
    np.testing.assert_allclose([new.params[p] for p in s3.params], list(s3.params.values()), rtol=1e-12, atol=0)
    table = {t["name"]: t for t in csv.DictReader((out / "campaign.csv").read_text().splitlines())}
    assert float(table["s1"]["Ma"]) == new.params["Ma"]
    assert main(run) == 0  # the results now match their records
    printed = capsys.readouterr().out
    assert "(0 estimated now, 2 finished earlier)" in printed and "changed" not in printed
    (out / "results" / "s0.sha256").unlink()  # a result of an older ped_jax: from which data, unknown
    assert main(run) == 0
    printed = capsys.readouterr().out
    assert "s0: its result has no record hash (an older ped_jax's, or its write was interrupted); " \
           "re-estimated" in printed and "(1 estimated now, 1 finished earlier)" in printed, printed
    s0 = tmp_path / "flights" / "s0.csv"
    assert (out / "results" / "s0.sha256").read_text() == f"{hashlib.sha256(s0.read_bytes()).hexdigest()}  {s0}\n"


# -- records whose result files would collide ------------------------------------------------------
def test_records_whose_result_files_collide_are_refused_naming_the_files(tmp_path):
    cfg = {"model": {"function": "helpers:stable_model"}, "data": {"inputs": ["de"], "outputs": ["alpha", "q"]},
           "campaign": {"table": "table.csv"}}
    (tmp_path / "table.csv").write_text("file,name,mach\na.csv,flight 1,0.5\nb.csv,flight_1,0.6\n"
                                        "c.csv,flight/1,0.7\nd.csv,flight_2,0.8\n")
    with pytest.raises(ValueError) as err:
        pj.run_campaign(cfg, tmp_path / "out", base=tmp_path)
    text = str(err.value)
    assert text.startswith("campaign.table: records 'flight 1' (a.csv, line 2), 'flight_1' (b.csv, line 3) "
                           "and 'flight/1' (c.csv, line 4) would write the same result file "
                           "results/flight_1.json"), text
    assert "give them a name column" not in text and "name column" in text and "d.csv" not in text
    for sub, name in (("one", "flight_1"), ("two", "flight_1"), (".", "flight 1")):  # named after their files
        (tmp_path / "flights" / sub).mkdir(parents=True, exist_ok=True)
        (tmp_path / "flights" / sub / f"{name}.csv").write_text("t,de,alpha,q\n")
    cfg["campaign"] = {"records": "flights/**/*.csv"}
    with pytest.raises(ValueError) as err:
        pj.run_campaign(cfg, tmp_path / "out", base=tmp_path)
    text = str(err.value)
    for f in ("'flights/flight 1.csv'", "'flights/one/flight_1.csv'", "'flights/two/flight_1.csv'",
              "results/flight_1.json", "rename", "name column"):
        assert f in text, (f, text)
    assert text.startswith("campaign.records: files "), text
    assert not (tmp_path / "out").exists()


# -- Ctrl-C twice -------------------------------------------------------------------------------------
def test_a_second_ctrl_c_exits_cleanly_with_the_results_kept(campaign, tmp_path):
    """``python -m ped_jax campaign`` resuming: Ctrl-C as it starts estimating, and again while the
    interpreter runs its exit handlers (JAX's clean_up; here a slow one, so that it lands there)."""
    d, _, _ = campaign
    cfg, out, flag = _short_campaign(d, tmp_path, model="helpers:stable_model_slow_exit"), tmp_path / "out", \
        tmp_path / "exit.flag"
    # the folder as a run interrupted before s1 leaves it: the manifest, s0's result, its record's hash
    plan, s0 = load(cfg, None), tmp_path / "flights" / "s0.csv"
    cio.write_manifest(out, plan.fingerprint, plan.sections, pj.__version__)
    shutil.copy(d / "straight" / "results" / "s0.json", out / "results" / "s0.json")
    cio.write_record_hash(out, "s0", cio.record_hash(s0), s0)
    kept = {p.name: p.read_bytes() for p in (out / "results").iterdir()}
    repo = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen([sys.executable, "-m", "ped_jax", "campaign", str(cfg), "--out", str(out)],
                            cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join([str(repo), str(repo / "tests")]),
                                 "JAX_PLATFORMS": "cpu", "PYTHONUNBUFFERED": "1",
                                 "PED_JAX_TEST_EXIT_FLAG": str(flag)})
    err = []
    for line in proc.stderr:
        err.append(line)
        if line.startswith("campaign [") and "0/1" in line:  # the bar's first line: estimating starts
            break
    proc.send_signal(signal.SIGINT)
    printed, err = H.second_ctrl_c(proc, flag, err)
    assert "exit handlers running" in err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    if proc.returncode == 130:
        assert f"interrupted; 1 result is kept in {str(out / 'results')!r}: run the same command again" in err, err
        assert {p.name: p.read_bytes() for p in (out / "results").iterdir()} == kept
    else:  # the signal came too late: then the campaign is complete
        assert proc.returncode == 0 and "(1 estimated now, 1 finished earlier)" in printed, (proc.returncode, err)
    assert not list(out.rglob("*.part"))
