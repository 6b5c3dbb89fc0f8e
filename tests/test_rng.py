"""The one rule for random state (auv_excite.core.rng), and that the entry points use it."""

from __future__ import annotations

import numpy as np
import pytest

from auv_excite.core.rng import RandomStateError, as_generator
from auv_excite.design.pso import PSOOptions, minimize_pso
from auv_excite.models.noise import add_noise
from auv_excite.signals import random_aprbs


def test_seeds_reproduce_generators_continue_and_none_is_fresh():
    a, b = as_generator(5).random(4), as_generator(np.int64(5)).random(4)
    np.testing.assert_array_equal(a, b)
    ss = np.random.SeedSequence(5)
    np.testing.assert_array_equal(as_generator(ss).random(4), np.random.default_rng(ss).random(4))
    g = np.random.default_rng(1)
    assert as_generator(g) is g  # the caller's stream continues
    assert not np.array_equal(as_generator(None).random(4), as_generator(None).random(4))


@pytest.mark.parametrize("bad", [-1, "seed", 1.5, True, [1, 2]])
def test_anything_else_is_refused_saying_what_is_allowed(bad):
    with pytest.raises(RandomStateError, match="non-negative") as info:
        as_generator(bad, what="rng")
    assert isinstance(info.value, ValueError) and isinstance(info.value, TypeError)


def test_noise_signals_and_pso_share_the_rule():
    y = np.ones((10, 2))
    np.testing.assert_array_equal(add_noise(y, [0.1, 0.2], 3), add_noise(y, [0.1, 0.2], 3))
    for call in (
        lambda r: add_noise(y, [0.1, 0.2], r),
        lambda r: random_aprbs(0.05 * np.arange(200), -0.1, 0.1, 0.5, rng=r),
        lambda r: minimize_pso(
            lambda x: x[:, 0], [(0, 1)], options=PSOOptions(particles=4, iterations=1), rng=r
        ),
    ):
        with pytest.raises(ValueError, match="rng: a seed must be a non-negative integer"):
            call(-3)
