"""dspear-jax: D-SPEAR and its baselines in JAX."""
