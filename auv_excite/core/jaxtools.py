"""JAX set-up shared by every module that traces models.

- 64-bit floats: the Fisher information needs sensitivities that agree with finite
  differences to 1e-5 relative, which 32-bit floats cannot give; switched on once, here,
  before any array is created.
- A persistent compilation cache (``AUV_EXCITE_JAX_CACHE``, default
  ``~/.cache/auv-excite/jax``; set it to an empty string to switch it off): the 6-DOF
  sensitivity scan takes tens of seconds to compile, and every CLI call, node and test
  process would otherwise pay that again.
- :func:`fence` / :func:`fenced`: a fusion boundary for forward-mode sensitivities (below).
"""

import contextlib
import os
import threading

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

__all__ = ["fence", "fenced", "jax", "jnp"]

_FENCE = threading.local()


@contextlib.contextmanager
def fenced(pred):
    """Trace the body of a scan with :func:`fence` switched on.

    ``pred`` is an *unbatched* traced boolean that is True at run time (the scan's step
    counter ``i >= 0``): XLA cannot fold it away, and ``vmap`` keeps a conditional on it a
    conditional (a batched predicate would turn it into a ``select``).
    """
    previous = getattr(_FENCE, "pred", None)
    _FENCE.pred = pred
    try:
        yield
    finally:
        _FENCE.pred = previous


def fence(values):
    """``values`` (a tuple of scalars or arrays), materialised once inside a fenced scan.

    XLA's CPU compiler fuses cheap elementwise producers into *every* consumer fusion.
    Under forward-mode autodiff (30 tangents of the 6-DOF model) every tangent fusion of
    the state derivative then recomputes the whole chain behind it, and the primal values
    per tangent element: the compiled 6-DOF step did ~5 times the necessary work. A
    conditional on a run-time predicate is a fusion boundary XLA keeps
    (``optimization_barrier`` is removed by the CPU pipeline), so the values behind it are
    computed once. The result is bit-for-bit the same; outside :func:`fenced` this is the
    identity.
    """
    pred = getattr(_FENCE, "pred", None)
    if pred is None:
        return values
    arrays = tuple(jnp.asarray(v, dtype=float) for v in values)
    return jax.lax.cond(pred, lambda t: t, lambda t: tuple(a * 1.0 for a in t), arrays)
