import os
import sys

os.environ.setdefault("MPLBACKEND", "Agg")
sys.path.insert(0, os.path.dirname(__file__))

import jax  # noqa: E402

import ped_jax  # noqa: E402,F401  (enables float64)

jax.config.update("jax_numpy_rank_promotion", "raise")
