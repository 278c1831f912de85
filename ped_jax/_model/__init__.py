"""The model and its equations: ``Model``/``LinearModel``, coupling (KO/KOI), fingerprints, integration.

Holds the model classes and their parameters (``_model``: ``Model.derivative`` is where
the coupling is applied, x' = f(KO∘x + KOI∘y, u, θ), for a general model row by row through
``_rows``), the coupling matrices KO and KOI, their rules (2b)-(2e) and coupling groups
(``_coupling``), the structure fingerprint that keys the compiled programs (``_fingerprint``;
its bytes in ``_fingerprint_encoding``), the dependency analysis of the state equations
(``_dependency``), the Runge-Kutta scan (``_integrate``), a general model's decoupled rows
(``_rows``) and the jaxpr rewrites behind them (``_jaxpr``, ``_hold``).

May import: ``ped_jax._data``, ``ped_jax._types``, ``ped_jax._compile``; nothing above.
"""
