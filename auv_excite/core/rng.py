"""One rule for the random state every stochastic function of auv-excite takes.

``rng`` may be None (fresh OS entropy: not reproducible), a non-negative int seed or a
``numpy.random.SeedSequence`` (a new Generator, reproducible), or a
``numpy.random.Generator`` (used as is, so that a caller's stream continues). This is
scipy's ``rng`` convention (SPEC 7), normalised once at the public entry point.
"""

from __future__ import annotations

import numpy as np

from auv_excite.core.errors import AuvExciteError

__all__ = ["RandomStateError", "as_generator"]


class RandomStateError(AuvExciteError, TypeError):
    """``rng`` is neither None, a non-negative int, a SeedSequence nor a Generator.

    A ``ValueError`` (as every auv-excite input error) and a ``TypeError`` (as numpy's own
    ``default_rng`` raises for a wrong type).
    """


def as_generator(rng=None, what: str = "rng") -> np.random.Generator:
    """Normalise ``rng`` to a ``numpy.random.Generator`` (see the module doc).

    Parameters
    ----------
    rng : None, int, numpy.random.SeedSequence or numpy.random.Generator
    what : str
        The argument's name, for the error message.
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (bool, np.bool_)):
        pass  # a bool is an int to Python, never a meant seed
    elif isinstance(rng, (int, np.integer)):
        if rng < 0:
            raise RandomStateError(f"{what}: a seed must be a non-negative integer, got {rng}")
        return np.random.default_rng(int(rng))
    elif rng is None or isinstance(rng, np.random.SeedSequence):
        return np.random.default_rng(rng)
    raise RandomStateError(
        f"{what}: expected None, a non-negative int seed, a numpy SeedSequence or a numpy "
        f"Generator, got {type(rng).__name__}"
    )
