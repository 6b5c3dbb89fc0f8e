"""JAX set-up shared by every module that traces models.

The Fisher information needs sensitivities that agree with finite differences to 1e-5
relative, which 32-bit floats cannot give; 64-bit floats are switched on once, here,
before any array is created.
"""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

__all__ = ["jax", "jnp"]
