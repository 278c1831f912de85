"""Published experiments reproduced with ped_jax (``paper1990``: Preissler & Schaeufele, 1990)."""
