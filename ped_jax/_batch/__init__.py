"""Batches and campaigns: many maneuvers estimated at once, and folders of records between flights.

``_rounds`` runs a batch's estimations in rounds of a few passes on a set of lanes (the
engine of ``estimate_batch``); ``_campaign`` is ``run_campaign``, with its configuration
(``_config``), its records and result files (``_records``) and its plots (``_plot``).

May import: ``ped_jax._cli`` (the configuration files' checks), ``ped_jax._oem``,
``ped_jax._results``, ``ped_jax._model``, ``ped_jax._data`` and the top-level helpers.
"""
