"""ped_jax: output-error estimation of aerodynamic derivatives with equation decoupling.

Importing ped_jax enables float64 in JAX (``jax_enable_x64``): the unstable
integrations and the Cramer-Rao bounds need it.
"""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
