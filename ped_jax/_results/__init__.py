"""Results and reporting: ``EstimationResult``, residual statistics, CR bounds' corrections, summary, modes.

``_results`` holds the result and its JSON, ``_history`` what the iterations did (the
per-iteration history, each stage's record), ``_legacy`` the renaming of documents written
by earlier versions, ``_residuals`` the residual diagnostics
and the corrections of the Cramér-Rao bounds for coloured residuals, ``_summary`` the
engineer's text, ``_modal`` the modes of the linearised model with their CR bounds,
``_json_check`` the check of a result document, ``_filter_info`` the Kalman filter of a
filter error estimate, ``_plot_style`` the look of the plots.

May import: ``ped_jax._model``, ``ped_jax._data`` and the top-level helpers; never the
engines above it (``_oem``, ``_fem``, ``_batch``, ``_cli``).
"""
