"""Batched estimation: rounds against a plain vmap, against one maneuver alone, over devices.

For 256 noise realisations of two cases at the paper's scale (236 samples at 0.0125 s):

- ``fighter``: the linear unstable fighter, schedule decoupled 4, q decoupled 10;
- ``longitudinal``: the paper-like nonlinear longitudinal model, default schedule;

side by side in one process, medians of interleaved repeats after a warm-up:

- ``one``: ``ped_jax.estimate`` on each of the first maneuvers alone (time per maneuver);
- ``vmap``: every maneuver on a lane of its own, one round until the slowest has finished
  (what ``estimate_batch`` did before the rounds);
- ``rounds``: ``estimate_batch`` as it is (rounds of a few passes, converged members leave).

Reported: per-maneuver cost against one alone (target >= 4x cheaper for 256), and the lane
passes the batch spent against the sum of the members' own passes (target <= 1.3x).
``--devices K`` repeats the rounds in a subprocess with K CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=K``): the lanes sharded over them.
``--processes K`` repeats them in K JAX processes on this host (``jax.distributed`` over
localhost, one CPU device each), with one alone and the batch in process 0 alone
(the others waiting) interleaved beside them.

    python benchmarks/batch_rounds.py                 # full run (several minutes)
    python benchmarks/batch_rounds.py --quick         # smoke run: 16 maneuvers, the fighter

Prints a table and writes benchmarks/results/batch_rounds.json (``--quick``: batch_rounds_quick.json).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import _common as C  # noqa: I001  (puts the repository on sys.path)
import jax
import numpy as np

import models as BM
import ped_jax as pj
from ped_jax._seam import estimate_batch_rounds

TARGETS = {"per_maneuver_gain": 4.0, "lane_passes_over_member_passes": 1.3}


def case(name: str, M: int):
    if name == "fighter":
        model, clean, noise = BM.unstable_model(), BM.unstable_maneuver(noise=False), BM.UNSTABLE_NOISE
        kw = dict(start=BM.unstable_start(), schedule=[("decoupled", 4), ("q decoupled", 10)])
    else:
        model, clean, noise = BM.longitudinal_model(), BM.longitudinal_maneuver(noise=None), BM.NOISE
        kw = dict(start=BM.longitudinal_start(), schedule=None)
    ms = []
    for k in range(M):
        rng = np.random.default_rng(1000 + k)
        ms.append(clean.with_outputs({o: clean.outputs[o] + s * rng.standard_normal(clean.n_samples)
                                      for o, s in noise.items()}, name=f"m{k}"))
    return model, ms, kw


def measure(name: str, M: int, repeats: int, n_one: int, devices: bool = False) -> dict:
    model, ms, kw = case(name, M)
    out = {}
    timer = C.Interleaved()
    one_times: list[float] = []
    single_times: list[float] = []  # process 0's batch on its own device, beside the processes' rounds
    if jax.process_count() > 1:  # one alone on process 0 while the others wait, interleaved with the rounds
        from jax.experimental import multihost_utils

        def on_process_0(key, fn, times):
            def run():
                if jax.process_index() == 0:
                    t = time.perf_counter()
                    out[key] = fn()
                    times.append(time.perf_counter() - t)
                multihost_utils.sync_global_devices(key)
            return run

        timer.add("one", on_process_0("one", lambda: [pj.estimate(model, m, **kw) for m in ms[:n_one]], one_times))
        timer.add("single", on_process_0("single", lambda: estimate_batch_rounds(
            model, ms, **kw, devices=jax.local_devices()[:1]), single_times))
    elif not devices:
        timer.add("one", lambda: [pj.estimate(model, m, **kw) for m in ms[:n_one]])
        timer.add("vmap", lambda: out.__setitem__("vmap", estimate_batch_rounds(model, ms, passes_per_round=None,
                                                                                 **kw)))
    devs = {"devices": jax.devices()} if devices else {}  # every forced device, or every process's
    timer.add("rounds", lambda: out.__setitem__("rounds", estimate_batch_rounds(model, ms, **kw, **devs)))
    timer.run(repeats)
    row = {"M": M, "devices": len(jax.devices())}
    one = (float(np.median(one_times[1:])) / n_one if one_times else None) if devices else timer.median("one") / n_one
    row["one_s"] = one
    for key in ("vmap", "single", "rounds"):
        if key not in out:
            continue
        results, stats = out[key]
        total = float(np.median(single_times[1:])) if key == "single" else timer.median(key)
        its = [r.iterations for r in results]
        row[key] = {"total_s": total, "per_maneuver_s": total / M, "compile_s": timer.compile_time(key),
                    "gain_over_one": C.ratio(one, total / M) if one else None,
                    "lane_passes": stats["lane_passes"], "member_passes": stats["member_passes"],
                    "lane_passes_over_member_passes": stats["overhead"], "rounds": stats["rounds"],
                    "lane_buckets": list(stats["lane_buckets"]),
                    "converged": sum(r.status is pj.Status.CONVERGED for r in results),
                    "iterations_median": float(np.median(its)), "iterations_max": int(max(its))}
    if "vmap" in out:
        a, b = out["vmap"][0], out["rounds"][0]
        row["rounds_vs_vmap_max_rel_param_diff"] = max(
            abs(x.params[k] - y.params[k]) / max(abs(y.params[k]), 1e-300) for x, y in zip(a, b) for k in y.free)
    return row


def _subprocess(name, M, repeats, k, quick):
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={k}"}
    code = (f"import sys; sys.path.insert(0, {str(C.HERE)!r}); import json, batch_rounds as B; "
            f"print('ROW', json.dumps(B.measure({name!r}, {M}, {repeats}, 0, devices=True)))")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=3000)
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    return json.loads(r.stdout.split("ROW", 1)[1])


def _processes(name, M, repeats, k):
    """The rounds in k JAX processes on this host (``jax.distributed``, one CPU device each): the
    lanes sharded over them.  Returns process 0's row."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    env = {key: v for key, v in os.environ.items() if key != "XLA_FLAGS"} | {"JAX_PLATFORMS": "cpu"}
    code = ("import sys, json, jax; p = int(sys.argv[1]); "
            "jax.config.update('jax_cpu_collectives_implementation', 'gloo'); "
            f"jax.distributed.initialize(coordinator_address='127.0.0.1:{port}', num_processes={k}, "
            "process_id=p, initialization_timeout=120); "
            f"sys.path.insert(0, {str(C.HERE)!r}); import batch_rounds as B; "
            f"row = B.measure({name!r}, {M}, {repeats}, 16, devices=True); "
            "print('ROW', json.dumps(row)) if p == 0 else None")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(p)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for p in range(k)]
    outs = [p.communicate(timeout=3000) for p in procs]
    if any(p.returncode != 0 for p in procs):
        raise RuntimeError("\n".join(err[-2000:] for _, err in outs))
    row = json.loads(outs[0][0].split("ROW", 1)[1])
    single = {**row, "processes": 1, "devices": 1, "rounds": row.pop("single"), "beside": k}
    return [single, {**row, "processes": k}]


def table(report) -> str:
    head = ["case", "M", "processes", "devices", "one alone [ms]", "vmap: per maneuver [ms]", "rounds: per maneuver [ms]",
            "gain vmap", "gain rounds", "lane/member passes vmap", "lane/member passes rounds", "lane buckets"]
    rows = []
    for name, c in report["cases"].items():
        for r in c["rows"]:
            v, d = r.get("vmap"), r["rounds"]
            rows.append([name, r["M"], r.get("processes", 1), r["devices"], C.ms(r["one_s"]) if r["one_s"] else "—",
                         C.ms(v["per_maneuver_s"]) if v else "—", C.ms(d["per_maneuver_s"]),
                         C.rfmt(v["gain_over_one"]) if v else "—", C.rfmt(d["gain_over_one"]),
                         C.rfmt(v["lane_passes_over_member_passes"]) if v else "—",
                         C.rfmt(d["lane_passes_over_member_passes"]), "/".join(map(str, d["lane_buckets"]))])
    return C.markdown_table(head, rows)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--cases", default="fighter,longitudinal")
    ap.add_argument("--M", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--devices", type=int, default=0, help="also run the rounds on this many forced CPU devices "
                    "(0: not; on CPU they share the cores, see ped_jax._batch._rounds.default_devices)")
    ap.add_argument("--processes", type=int, default=0, help="also run the rounds in this many JAX processes on "
                    "this host (jax.distributed, one CPU device each; 0: not)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    cases = ["fighter"] if a.quick else a.cases.split(",")
    M = a.M or (16 if a.quick else 256)
    repeats = a.repeats or (1 if a.quick else 3)
    n_one = 4 if a.quick else 16
    report = {"machine": C.machine(), "mode": "quick" if a.quick else "full", "targets": TARGETS, "cases": {}}
    t0 = time.perf_counter()
    for name in cases:
        rows = [measure(name, M, repeats, n_one)]
        extra = []
        if a.devices > 1 and not a.quick:
            extra.append(_subprocess(name, M, repeats, a.devices, a.quick))
        if a.processes > 1 and not a.quick:
            extra += _processes(name, M, repeats, a.processes)
        for row in extra:  # one alone as measured beside these rounds, else in this process
            row["one_s"] = row["one_s"] or rows[0]["one_s"]
            row["rounds"]["gain_over_one"] = C.ratio(row["one_s"], row["rounds"]["per_maneuver_s"])
            rows.append(row)
        report["cases"][name] = {"rows": rows}
        print(f"  {name}: done", flush=True)
    report["wall_s"] = time.perf_counter() - t0
    print(f"Machine: {C.machine_line(report['machine'])}.")
    print(f"Medians of {repeats} interleaved repeats after a warm-up; gains are one alone over the batch's "
          "time per maneuver.\n")
    print(table(report))
    path = C.write_json("batch_rounds_quick.json" if a.quick else "batch_rounds.json", report, a.out)
    print(f"\nwrote {path}")
    return report


if __name__ == "__main__":
    main()
