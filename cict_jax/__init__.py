"""cict_jax: CICT (continuous intention to continuous trajectory) in JAX/Flax."""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("cict_jax")
except _metadata.PackageNotFoundError:  # imported from a source tree that is not installed
    __version__ = "0.0.0+unknown"
