"""cict_jax: CICT (continuous intention to continuous trajectory) in JAX/Flax."""
