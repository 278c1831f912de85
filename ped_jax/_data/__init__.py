"""Records: the ``Maneuver`` and the loaders that make one.

Holds the maneuver (``_maneuver``: time, inputs, measured outputs and states) and its
loaders and writers by format: arrays and DataFrames (``_arrays``), CSV and ASCII text
(``_text``), ``.npz`` (``_npz``) and MATLAB (``_mat``); what they share: the loaded
channels checked into a maneuver (``_channels``), file heads and atomic writes
(``_files``) and derived channels (``_derived``).  ``_io`` names the loaders and
writers in one module and states the conventions of their error messages.

May import: ``ped_jax._types`` only; the bottom of the package.
"""
