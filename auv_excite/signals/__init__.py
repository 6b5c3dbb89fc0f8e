"""Input signals sampled on a time grid: APRBS (Eq. 13), PRBS, multisine, 3-2-1-1, zigzag.

Every generator takes the grid ``t = dt * arange(N)`` [s] (see :func:`time_grid`) and
returns the input as an array ``[N, channels]`` in SI units ([rad] for fins, [N] for
thrust), held over each sample period (zero-order hold). Stochastic generators take
``rng`` (None, int seed, numpy SeedSequence or Generator). Times that are not on the
grid are snapped to it, as each generator documents.
"""

from auv_excite.signals._common import SignalError, time_grid
from auv_excite.signals.aprbs import (
    AprbsSchedule,
    aprbs_from_levels,
    random_aprbs,
    random_aprbs_schedule,
)
from auv_excite.signals.doublet import doublet, pulse_sequence, three_two_one_one
from auv_excite.signals.multisine import multisine, multisine_harmonics
from auv_excite.signals.prbs import MLS_TAPS, mls, prbs
from auv_excite.signals.zigzag import zigzag

__all__ = [
    "MLS_TAPS",
    "AprbsSchedule",
    "SignalError",
    "aprbs_from_levels",
    "doublet",
    "mls",
    "multisine",
    "multisine_harmonics",
    "prbs",
    "pulse_sequence",
    "random_aprbs",
    "random_aprbs_schedule",
    "three_two_one_one",
    "time_grid",
    "zigzag",
]
