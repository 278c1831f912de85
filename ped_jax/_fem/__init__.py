"""The filter error method: a Kalman filter inside the output-error estimation.

``_filter`` holds the steady-state (and time-varying) Kalman filter over the maneuver,
``_extended`` its extended form for nonlinear models, ``_core`` the innovations, their
Jacobian and the information matrix, ``_solve`` the Gauss-Newton iteration with the
measurement-noise update, ``_continuous`` the reference toolbox's formulation
(``formulation="continuous"``), ``_options`` the options object, ``_result`` the reading of
a solution into an ``EstimationResult``, ``_estimate`` the entry points ``estimate_fem`` and
``estimate_fem_batch`` (the filter kept with a result, ``FilterInfo``, is in ``_results``).

May import: ``ped_jax._oem``, ``ped_jax._results``, ``ped_jax._model``, ``ped_jax._data``
and the top-level helpers; never ``_batch`` or ``_cli``.
"""
