"""Shared benchmark helpers: the machine, interleaved timing, problem arrays, tables, JSON."""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run as `python benchmarks/X.py` from a checkout
    sys.path.insert(0, str(ROOT))
HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
RESULTS = HERE / "results"

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ped_jax as pj  # noqa: E402  (enables float64)
from ped_jax._seam import functions, prepare_problem  # noqa: E402  (the documented internal seam)


def machine() -> dict:
    """What the numbers ran on."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    versions = {}
    for mod in ("jax", "jaxlib", "optimistix", "equinox", "lineax", "numpy", "scipy"):
        try:
            versions[mod] = __import__(mod).__version__
        except Exception:  # noqa: BLE001
            versions[mod] = None
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {
        "cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
        "python": platform.python_version(), "jax_backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()], "versions": versions,
        "load_average_at_start": load,
    }


def machine_line(m: dict) -> str:
    v = m["versions"]
    return (f"{m['cpu']}, {m['cores']} cores, {m['jax_backend'].upper()}; Python {m['python']}, "
            f"jax {v['jax']}, optimistix {v['optimistix']}, numpy {v['numpy']}, scipy {v['scipy']}"
            + (f"; load average at start {m['load_average_at_start'][0]:.1f}" if m["load_average_at_start"] else ""))


@contextlib.contextmanager
def compile_cache_off():
    """ped_jax's persistent compile cache off while the block runs (every program compiles),
    then as it was: a benchmark run inside a test process leaves the cache to the tests after it."""
    was = {k: getattr(jax.config, k) for k in ("jax_compilation_cache_dir", "jax_enable_compilation_cache")}
    pj.set_cache_dir(None)
    try:
        yield
    finally:
        for k, v in was.items():
            jax.config.update(k, v)


def block(x):
    return jax.block_until_ready(x)


class Interleaved:
    """Time several callables in interleaved rounds: medians over repeats after a warm-up.

    ``add(name, fn)``: fn() runs one measurement (it must block on its result).
    ``first`` holds the wall time of each warm-up call (compile included).
    """

    def __init__(self):
        self.fns: dict[str, Callable] = {}
        self.first: dict[str, float] = {}
        self.times: dict[str, list[float]] = {}

    def add(self, name: str, fn: Callable, warm: bool = True):
        self.fns[name] = fn
        self.times[name] = []
        if warm:
            t = time.perf_counter()
            fn()
            self.first[name] = time.perf_counter() - t

    def run(self, repeats: int, inner: Callable[[str], int] | None = None):
        for _ in range(repeats):
            for name, fn in self.fns.items():
                n = inner(name) if inner else 1
                t = time.perf_counter()
                for _ in range(n):
                    fn()
                self.times[name].append((time.perf_counter() - t) / n)

    def median(self, name: str) -> float:
        return float(np.median(self.times[name])) if self.times.get(name) else math.nan

    def compile_time(self, name: str) -> float:
        """First call minus the median warm call: the compile time (and first-call overheads)."""
        return max(self.first.get(name, math.nan) - self.median(name), 0.0)


# -- the estimation problem as arrays, for the Jacobian timings --------------------------------
class Problem:
    """One (model, maneuvers, coupling) set up as ped_jax.estimate does, with jitted pieces."""

    def __init__(self, model, maneuvers, start, coupling, fixed=()):
        self.prep = prepare_problem(model, maneuvers, start=start, fixed=fixed)
        self.setup, self.data = self.prep.setup, self.prep.data
        self.KO = self.prep.KO(coupling)
        ny = len(model.outputs)
        # built on the host and put on the device: eager jnp ops would each compile a program
        self.W = jax.device_put(np.broadcast_to(np.eye(ny), (len(self.data), ny, ny)))
        self.z0 = self.setup.z0
        f = functions(self.prep)
        r = f["residual"]

        def solver_view(fn):  # what optimistix would do with the residual: linearize, materialise
            def J(z, KO, W, tr, fixed, data):
                _, lin = jax.linearize(lambda zz: fn(zz, KO, W, tr, fixed, data), z)
                return jax.vmap(lin, out_axes=1)(jnp.eye(z.shape[0]))
            return J

        def central(z, KO, W, tr, fixed, data, rel=1e-6):
            h = rel * jnp.maximum(jnp.abs(z), 1.0)
            E = jnp.diag(h)
            up = jax.vmap(lambda e: r(z + e, KO, W, tr, fixed, data))(E)
            dn = jax.vmap(lambda e: r(z - e, KO, W, tr, fixed, data))(E)
            return ((up - dn) / (2.0 * h[:, None])).T

        self.fns = {
            "residual": jax.jit(r),
            "jacobian_dense": jax.jit(lambda *a: f["jacobian_dense"](*a)[1]),
            "jacobian_dense_solver": jax.jit(solver_view(r)),
            "jacobian_structured": jax.jit(lambda *a: f["jacobian_structured"](*a)[1]),
            "jax_fd": jax.jit(central),
            "jacrev": jax.jit(jax.jacrev(r)),
        }

    @property
    def args(self):
        return (self.z0, self.KO, self.W, self.setup.tr, self.setup.fixed_values, self.data)

    def call(self, name):
        return block(self.fns[name](*self.args))


# -- output --------------------------------------------------------------------------------------
def markdown_table(headers, rows) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def ms(x) -> str:
    return "—" if x is None or not np.isfinite(x) else (f"{1e3 * x:.3g}" if x < 1 else f"{1e3 * x:,.0f}")


def sec(x) -> str:
    return "—" if x is None or not np.isfinite(x) else f"{x:.2f}"


def ratio(a, b):
    if a is None or b is None or not (np.isfinite(a) and np.isfinite(b)) or b == 0:
        return None
    return float(a / b)


def rfmt(x) -> str:
    return "—" if x is None else f"{x:.2f}×"


def _clean(o):
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (np.floating, float)):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    return o


def write_json(name: str, obj: dict, out_dir: Path | None = None) -> Path:
    d = Path(out_dir) if out_dir else RESULTS
    d.mkdir(parents=True, exist_ok=True)
    path = d / name
    path.write_text(json.dumps(_clean(obj), indent=2))
    return path
