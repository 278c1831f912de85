"""Smoke runs of the benchmark scripts (--quick, on the smallest sizes): they run, write their
results, and the methods agree on the estimates.  Timings are never asserted."""

import json
import os
import sys

import numpy as np
import pytest

BENCH = os.path.join(os.path.dirname(__file__), "..", "benchmarks")
sys.path.insert(0, BENCH)

import coupled_vs_decoupled  # noqa: E402
import scaling  # noqa: E402


def test_coupled_vs_decoupled_quick(tmp_path, capsys):
    report = coupled_vs_decoupled.main(["--quick", "--cases", "unstable", "--couplings", "coupled,decoupled",
                                        "--out", str(tmp_path)])
    text = capsys.readouterr().out
    assert "| coupling |" in text and "scipy" in text
    saved = json.loads((tmp_path / "coupled_vs_decoupled_quick.json").read_text())
    assert set(saved) >= {"machine", "cases", "ratios", "peers"}
    assert set(saved["peers"]) == {"scipy_fd_total_s", "jax_fd_jacobian_s", "jacrev_jacobian_s"}
    assert set(saved["ratios"]) >= {"decoupled_over_coupled_jacobian", "decoupled_over_coupled_iteration",
                                    "scipy_fd_over_ped_jax_total"}
    case = report["cases"]["unstable"]
    for key in ("compile_s", "residual_s", "jacobian_dense_s", "jacobian_structured_s", "iteration_s",
                "iterations", "total_s", "final_cost"):
        assert key in case["decoupled"] and key in case["coupled"]
    # the unstable aircraft: coupled diverges, decoupled converges
    assert case["coupled"]["status"] == "diverged"
    dec = case["decoupled"]
    assert dec["status"] == "converged"
    # the Jacobians agree: structured and jacrev to rounding, central differences to their truncation
    for cp in ("coupled", "decoupled"):
        dev = case[cp]["jacobian_max_rel_deviation_from_jacfwd"]
        assert dev["jacobian_structured"] < 1e-12 and dev["jacrev"] < 1e-12 and dev["jax_fd"] < 1e-6
    # scipy's least_squares on a NumPy RK4 (FD Jacobian, same R relaxation) finds the same estimates
    peer = report["peers_by_case"]["unstable"]["decoupled"]
    assert peer["scipy_fd_status"] == "converged"
    for k, v in dec["estimates"].items():
        assert peer["scipy_fd_estimates"][k] == pytest.approx(v, rel=1e-4), k
        assert v == pytest.approx(coupled_vs_decoupled.BM.UNSTABLE_TRUTH[k], rel=0.1), k


def test_scaling_quick(tmp_path):
    # M = 16: the lanes of batch_rounds' quick run (the same fighter, schedule and data): programs shared
    report = scaling.main(["--quick", "--N", "250,500", "--M", "16", "--sections", "N,batch,traces",
                           "--batch-models", "fighter", "--out", str(tmp_path)])
    assert (tmp_path / "scaling_quick.json").exists() and (tmp_path / "scaling_quick.png").stat().st_size > 0
    truth = scaling._chain(scaling.N_PARAMS_FOR_N)[1]
    for row in report["N_sweep"]:
        assert row["structured"]["status"] == "converged"
        for k, v in row["structured"]["estimates"].items():
            assert v == pytest.approx(truth[k], rel=0.2, abs=0.05), k
    assert np.isfinite(report["exponent_N"])
    rows = report["batch"]["fighter"]["rows"]
    assert all(r["structured"]["converged"] == r["M"] for r in rows)
    for k, v in rows[-1]["structured"]["estimates_median"].items():
        assert v == pytest.approx(scaling.BM.UNSTABLE_TRUTH[k], rel=0.1), k
    traces = report["traces"]["structured"]
    assert traces["first_estimate"] > 0
    assert not traces["retraced_on_new_data"]


def test_compile_once_quick(tmp_path, capsys):
    import compile_once
    report = compile_once.main(["--quick", "--out", str(tmp_path)])
    assert "programs traced" in capsys.readouterr().out
    assert (tmp_path / "compile_once_quick.json").exists()
    assert report["fresh_process"]["status"] == "converged" == report["cached_process"]["status"]
    traced = report["programs_traced"]
    assert traced.pop("first Levenberg-Marquardt") == 1
    assert traced.pop("first coupled-only schedule") == 1
    assert traced == {k: 0 for k in traced}, traced


def test_decoupling_cost_quick(tmp_path):
    import decoupling_cost
    report = decoupling_cost.main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / "decoupling_cost_quick.json").exists()
    for case in report["cases"].values():
        assert all(np.isfinite(v) and v > 0 for v in case["ratios"].values())
        for coupling in ("coupled", "decoupled"):
            dense, structured = (case["timings"][coupling][j] for j in ("dense", "structured"))
            assert dense["status"] == structured["status"] and dense["iterations"] == structured["iterations"]
            for k, v in dense["estimates"].items():  # the two Jacobians take the same steps
                assert structured["estimates"][k] == pytest.approx(v, rel=1e-8, abs=1e-12), (coupling, k)


def test_batch_rounds_quick(tmp_path, capsys):
    import batch_rounds

    report = batch_rounds.main(["--quick", "--out", str(tmp_path)])
    assert "| case |" in capsys.readouterr().out
    assert (tmp_path / "batch_rounds_quick.json").exists()
    row = report["cases"]["fighter"]["rows"][0]
    assert row["rounds"]["converged"] == row["M"] == 16
    assert row["rounds"]["member_passes"] == row["vmap"]["member_passes"]
    assert row["rounds_vs_vmap_max_rel_param_diff"] < 1e-12


def test_fem_vs_decoupling_quick(tmp_path, capsys):
    import fem_vs_decoupling

    report = fem_vs_decoupling.main(["--quick", "--out", str(tmp_path)])
    assert "| case |" in capsys.readouterr().out
    assert (tmp_path / "fem_vs_decoupling_quick.json").exists()
    methods = report["cases"]["fighter"]["methods"]
    assert set(methods) == set(fem_vs_decoupling.METHODS)
    # the unstable fighter: coupled output error diverges, the coupled filter and decoupling converge
    assert methods["coupled"]["status"] == "diverged"
    assert methods["fem"]["status"] == "converged" == methods["decoupled_converged"]["status"]
    assert methods["fem"]["max_abs_offset_in_cr_std"] < 3.0
    for m in ("fem", "decoupled", "decoupled_converged"):
        assert all(np.isfinite(d["offset_in_cr_std"]) for d in methods[m]["derivatives"].values()), m
        assert methods[m]["warm_s"] > 0 and methods[m]["compile_s"] >= 0


def test_compile_cost_quick(tmp_path, capsys):
    import compile_cost

    report = compile_cost.main(["--quick", "--out", str(tmp_path)])
    assert "| program |" in capsys.readouterr().out
    assert (tmp_path / "compile_cost_quick.json").exists()
    (case,) = report["cases"]
    rows = {r["program"].split(",")[0].split(" of ")[0]: r for r in case["rows"]}
    assert set(rows) == {"bare jit(jacfwd(residual))", "estimate", "filter error method", "batch"}
    bare = case["rows"][0]
    assert bare["compile"] > 0 and bare["stablehlo_lines"] > 0 and bare["state_fn_calls"] > 0
    coupled, default = case["rows"][1:3]
    # a coupled schedule's program holds the model's equations once, as the bare Jacobian does;
    # the default one twice (the plain equations for its coupled stage, the decoupled rows)
    assert coupled["sines"] == bare["sines"] and coupled["state_fn_calls"] == bare["state_fn_calls"]
    assert default["sines"] <= 2 * bare["sines"] and default["state_fn_calls"] == 2 * bare["state_fn_calls"]
    assert coupled["status"] == default["status"] == "converged"
    for r in case["rows"]:
        assert r["first_call_s"] >= r["compile"] > 0, r["program"]


def test_input_design_quick(tmp_path, capsys):
    import input_design

    report = input_design.main(["--quick", "--seeds", "6", "--out", str(tmp_path)])
    assert "| case |" in capsys.readouterr().out
    saved = json.loads((tmp_path / "input_design_quick.json").read_text())
    assert set(saved) >= {"machine", "targets", "seeds", "cases"} and saved["seeds"] == 6
    assert (tmp_path / "input_design_short_period_quick.png").stat().st_size > 0
    case = report["cases"]["short_period"]
    worst = case["worst_rel"]
    assert set(worst) == {"designed", "3211", "multisine"}
    assert case["over_3211"] == pytest.approx(worst["3211"] / worst["designed"])
    assert sorted(case["predicted_rank"]) == sorted(case["sample_rank"]) == sorted(worst)
    for name, mc in case["monte_carlo"].items():
        # every seed estimated from the truth, the sample spread of the estimates of the order of the CR std
        assert mc["converged"] == mc["seeds"] == 6, name
        assert mc["predicted_worst_rel"] == pytest.approx(worst[name]), name
        assert all(0.2 < r < 3.0 for r in mc["sample_over_predicted"].values()), (name, mc["sample_over_predicted"])
        # the limits hold on every input: the peak at most the amplitude, |alpha| within its excursion
        assert case["limits"][name]["peak"]["de"] <= 1 + 1e-9, name
        assert case["limits"][name]["excursion"]["alpha"] <= 1 + 1e-9, name
