"""Built-in example data: the lateral-directional gust record behind ``ped_jax.examples``.

May import: ``ped_jax._oem``, ``ped_jax._model``, ``ped_jax._data``, ``ped_jax.inputs``.
"""
