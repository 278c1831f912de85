"""Ready-made models for real flight test cases.

``ped_jax.models.hfb320``: the HFB-320 Hansa Jet nonlinear longitudinal model.
``ped_jax.models.flight_path``: longitudinal flight path reconstruction (kinematics
with sensor biases and scale factors), to check a record's compatibility first.
"""
