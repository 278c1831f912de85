"""The version of ped_jax (one place: the package, the campaign manifests and pyproject agree)."""

__version__ = "0.1.0"
