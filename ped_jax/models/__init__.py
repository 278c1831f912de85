"""Ready-made models for real flight test cases.

``ped_jax.models.hfb320``: the HFB-320 Hansa Jet nonlinear longitudinal model.
"""
