"""Input design: inputs that maximise the Fisher information of chosen parameters.

``_family`` holds the input families (orthogonal multisines whose harmonic amplitudes and
phases are free, piecewise-constant steps at a given switching time) as functions of their
parameter vector; ``_information`` the information matrix M of the estimation model on an
input, from the estimator's own forward-mode sensitivities (:mod:`ped_jax._oem._jacobian`),
the design criteria and the limits (peak, rms, state excursions) held by scaling;
``_optimise`` the compiled optimisation (optimistix BFGS, vmapped over the starts) and the
final check of the limits; ``_report`` the :class:`InputDesign` it returns, with the
comparison inputs, a table and the plots.  The entry point is :func:`ped_jax.inputs.design`.

May import: ``ped_jax._oem``, ``ped_jax._results``, ``ped_jax._model``, ``ped_jax._data`` and the
top-level helpers (``_compile``, ``_status``, ``_types``).
"""
