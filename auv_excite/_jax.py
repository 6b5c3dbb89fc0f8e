"""JAX set-up shared by every module that traces models.

- 64-bit floats: the Fisher information needs sensitivities that agree with finite
  differences to 1e-5 relative, which 32-bit floats cannot give; switched on once, here,
  before any array is created.
- A persistent compilation cache (``AUV_EXCITE_JAX_CACHE``, default
  ``~/.cache/auv-excite/jax``; set it to an empty string to switch it off): the 6-DOF
  sensitivity scan takes tens of seconds to compile, and every CLI call, node and test
  process would otherwise pay that again.
"""

import os

import jax

jax.config.update("jax_enable_x64", True)

_cache_dir = os.environ.get(
    "AUV_EXCITE_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "auv-excite", "jax")
)
if _cache_dir:
    try:
        os.makedirs(_cache_dir, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", _cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    except OSError:  # read-only home: run without the cache
        pass

import jax.numpy as jnp  # noqa: E402

__all__ = ["jax", "jnp"]
