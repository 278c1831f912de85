"""The command line: ``python -m ped_jax run config.toml``, its configuration files and exit codes.

``_cli`` reads a configuration (model, data, estimation, output), runs it and writes the
results; ``_estimation`` turns its ``[estimation]`` table into the options of
``estimate`` or ``estimate_fem``.

May import: ``ped_jax._fem``, ``ped_jax._oem``, ``ped_jax._results``, ``ped_jax._model``,
``ped_jax._data``, ``ped_jax.plot`` and the top-level helpers; never ``_batch``.
"""
