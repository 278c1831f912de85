"""estimate_batch across processes: two JAX processes on localhost (jax.distributed), one CPU
device each, the lanes sharded over both; results equal one process's to 1e-12."""

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from helpers import TEST_XLA_FLAGS

import ped_jax as pj
from ped_jax import examples
from ped_jax._seam import estimate_batch_rounds

REPO = Path(__file__).resolve().parents[2]
NOISE = {"alpha": 2e-4, "q": 5e-4, "theta": 2e-4}
KW = {"start": {k: 1.3 * v for k, v in examples.UNSTABLE_TRUTH.items()},
      "schedule": [("decoupled", 4), ("q decoupled", 10)]}
N_MANY = 40
TIMEOUT_S = 300  # a process that waits on a collective its peer never joins fails the test


def maneuvers(n=8):
    """The fighter's 3211 at 1.5 s, a noise realisation (seed) per maneuver, named by index."""
    return [examples.unstable_linear_maneuver(n=120, noise=NOISE, seed=k, name=f"m{k}") for k in range(n)]


_WORKER = """
import json, sys
pid, port, out, tests, lane_bytes = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4], int(sys.argv[5])
import jax
jax.config.update("jax_cpu_collectives_implementation", "gloo")  # jax 0.10's default, named
jax.distributed.initialize(coordinator_address=f"127.0.0.1:{port}", num_processes=2, process_id=pid,
                           initialization_timeout=120)
sys.path[:0] = [tests, tests + "/batch"]  # helpers, and this file
import ped_jax as pj
from ped_jax._seam import estimate_batch_rounds
from test_multihost import KW, N_MANY, maneuvers
model = pj.examples.unstable_linear_model()
seen = []
# 32 lanes for 40 maneuvers: the queue refills lanes, then the tail moves into 16, each device
# gathering only its own lanes
res, many = estimate_batch_rounds(model, maneuvers(N_MANY), **KW, batch_size=32,
                                  on_result=lambda i, r: seen.append(i))
# the default lane count, each process reading a different free memory: process 1's holds eight
# lanes per device, 0's all 40; both must run the same lanes (the least), or a collective waits
# forever.  16 lanes in all: the program of the tail above serves (no third program to compile)
tight, stats = estimate_batch_rounds(model, maneuvers(N_MANY), memory_bytes=None if pid == 0 else 16 * lane_bytes,
                                     **KW)
dump = lambda rs: [dict(maneuvers=r.maneuvers, params=r.params, std=r.std) for r in rs]
json.dump(dict(processes=jax.process_count(), local=jax.local_device_count(), seen=seen, results=dump(res),
               tight=dump(tight), stats={k: stats[k] for k in ("devices", "lane_buckets")},
               many_buckets=many["lane_buckets"]), open(out, "w"))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_two(tmp_path, lane_bytes: int) -> list[dict]:
    """Both processes' JSON; fails as soon as one fails (its peer would wait on it), or at TIMEOUT_S."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # one CPU device per process
    env |= {"JAX_PLATFORMS": "cpu", "PED_JAX_CACHE_DIR": "off", "XLA_FLAGS": TEST_XLA_FLAGS}
    port = _free_port()
    outs = [tmp_path / f"process{p}.json" for p in (0, 1)]
    logs = [tmp_path / f"process{p}.log" for p in (0, 1)]
    files = [log.open("w") for log in logs]
    procs = [subprocess.Popen([sys.executable, "-c", _WORKER, str(p), str(port), str(outs[p]), str(REPO / "tests"),
                               str(lane_bytes)], env=env, cwd=REPO, stdout=files[p],
                              stderr=subprocess.STDOUT) for p in (0, 1)]
    deadline = time.monotonic() + TIMEOUT_S
    try:
        while any(p.poll() is None for p in procs) and all(p.poll() in (None, 0) for p in procs):
            if time.monotonic() > deadline:
                break
            time.sleep(0.2)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait()
        for f in files:
            f.close()
    tails = "\n".join(f"process {p}: {log.read_text()[-2000:]}" for p, log in enumerate(logs))
    assert all(p.returncode == 0 for p in procs), f"exit codes {[p.returncode for p in procs]} (-9: killed at {TIMEOUT_S} s):\n{tails}"
    return [json.loads(o.read_text()) for o in outs]


def _worst(a: list[dict], b: list, field: str) -> float:
    return max(abs(x[field][k] - getattr(y, field)[k]) / abs(getattr(y, field)[k]) for x, y in zip(a, b)
               for k in y.free)


@pytest.fixture(scope="module")
def alone():
    """In this one process (one device): the batch of 8 and one lane's bytes, and each of the
    N_MANY maneuvers estimated alone (a batch equals its members' single estimates to 1e-12)."""
    model = examples.unstable_linear_model()
    results, stats = estimate_batch_rounds(model, maneuvers(), **KW, devices=None)
    assert stats["devices"] == 1 and stats["lane_buckets"] == (8,)
    return results, stats["lane_bytes"], [pj.estimate(model, m, **KW) for m in maneuvers(N_MANY)]


@pytest.fixture(scope="module")
def two(tmp_path_factory, alone):
    return _run_two(tmp_path_factory.mktemp("multihost"), alone[1])


def test_two_processes_equal_one(two, alone):
    alone = alone[2]
    for p, got in enumerate(two):
        assert (got["processes"], got["local"]) == (2, 1)
        assert got["many_buckets"] == [32, 16]  # the tail gathered, each device from its own lanes
        assert sorted(got["seen"]) == list(range(N_MANY))  # each maneuver reported once
        assert [r["maneuvers"] for r in got["results"]] == [[f"m{k}"] for k in range(N_MANY)]  # input order
        assert _worst(got["results"], alone, "params") <= 1e-12, p
        assert _worst(got["results"], alone, "std") <= 1e-12, p


def test_lanes_span_both_processes(two, alone):
    """By default the lanes use every process's device (on CPU the cap on devices is per process),
    and the process with the least free memory sets the lanes of all."""
    alone = alone[2]
    for got in two:
        assert got["stats"] == {"devices": 2, "lane_buckets": [16]}  # eight lanes per device, on both
        assert _worst(got["tight"], alone, "params") <= 1e-12
        assert _worst(got["tight"], alone, "std") <= 1e-12
