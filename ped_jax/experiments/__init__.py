"""Published experiments reproduced with ped_jax (``paper1990``: Preissler & Schaeufele, 1990), and
``linear_demo``: the built-in linear demo (``python -m ped_jax demo-linear``)."""
