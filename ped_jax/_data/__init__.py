"""Records: the ``Maneuver`` and the loaders that make one.

Holds the maneuver (time, inputs, measured outputs and states), the text, CSV, npz and
MATLAB loaders and writers (``_io``, ``_mat``) and derived channels (``_derived``).

May import: ``ped_jax._types`` only; the bottom of the package.
"""
