import os
import sys

os.environ.setdefault("MPLBACKEND", "Agg")
# Before NumPy/SciPy load: batched LAPACK on XLA's pool with a multithreaded OpenBLAS can corrupt
# the heap (jax-ml/jax#39292).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

sys.path.insert(0, os.path.dirname(__file__))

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
