import os
import sys

os.environ.setdefault("MPLBACKEND", "Agg")
# Before NumPy/SciPy load: batched LAPACK on XLA's pool with a multithreaded OpenBLAS can corrupt
# the heap (jax-ml/jax#39292).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

sys.path.insert(0, os.path.dirname(__file__))

from helpers import TEST_XLA_FLAGS  # noqa: E402

# Before JAX starts its CPU backend, and inherited by every process a test starts: the tests
# compile several hundred programs and run most of them for milliseconds, so XLA's lowest
# backend (LLVM) optimisation level pays.  The suite took 350 s against 450 s on 2 cores (2026-12-18,
# empty compile cache); the programs run about 2x slower (the warm HFB-320 estimate 161 ms against
# 75 ms).  No level enables fast-math, so results do not depend on it:
# tests/oem/test_compile_level.py estimates at the default level in a process of its own and compares.
# A level the caller set in XLA_FLAGS wins.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {TEST_XLA_FLAGS}".strip()

import jax  # noqa: E402

import ped_jax  # noqa: E402,F401  (enables float64)

jax.config.update("jax_numpy_rank_promotion", "raise")


import pytest  # noqa: E402

from ped_jax._seam import release_near_map_limit  # noqa: E402


@pytest.fixture(autouse=True)
def _release_compiled_programs_near_the_map_limit():
    """Compiled programs are kept across tests, and dropped only when the process nears its limit
    of memory mappings.

    Why workers crashed late in full runs (aborts and segfaults inside XLA): every CPU executable
    maps its code in regions of its own (an estimation's program 230-390 of them), and Linux allows
    a process vm.max_map_count (65530) mappings.  A worker that had compiled a few hundred programs
    reached it; LLVM's next allocation failed ("LLVM compilation error: Cannot allocate memory")
    and the process died.  Reproduced by compiling 2100 small programs in one process: it died at
    63549 mappings.  Dropping every program after each module avoided it, at the price of
    recompiling (or reloading and re-tracing) what the next module shares; here they are dropped
    only past half the limit (ped_jax does the same before running a program of its own).
    """
    yield
    release_near_map_limit(every_s=0.0)  # also the tests' own programs, not only ped_jax's
