"""The standard inputs of a model, with the defaults an identification engineer would pick.

:func:`standard_input` gives, for any model, an input of a named kind on its channels
within its actuator limits, so that the CLI (``auv-excite signal``) and the comparisons of
the reproduction report use the same signals of the same length and bounds:

- ``"aprbs"``   random APRBS, levels uniform in the bounds, holds 1–5 s;
- ``"prbs"``    m-sequence of order 7, bit period 0.5 s (127 bits ≈ 63.5 s), the
  channels cyclically shifted against each other so that they are uncorrelated;
- ``"multisine"`` Schroeder-phased, orthogonal harmonics per channel, 1/T … 1 Hz;
- ``"3211"``    3-2-1-1 pulses of 1 s per unit (shorter when the channels would not fit),
  the channels one after another;
- ``"zigzag"``  the closed-loop 10°/10° zigzag (see :mod:`.zigzag`).

Fin channels use ±``amplitude`` [rad] about neutral; the thrust channel its band.
"""

from __future__ import annotations

import math

import numpy as np

from auv_excite.models import Model
from auv_excite.signals._common import SignalError, _check_fin_angle, _time_grid
from auv_excite.signals.aprbs import random_aprbs
from auv_excite.signals.doublet import three_two_one_one
from auv_excite.signals.multisine import multisine
from auv_excite.signals.prbs import prbs
from auv_excite.signals.zigzag import zigzag

__all__ = ["SIGNAL_KINDS", "standard_input", "channel_bounds"]

SIGNAL_KINDS = ("aprbs", "prbs", "multisine", "3211", "zigzag")


def channel_bounds(model: Model, amplitude: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel bounds: fins ±``amplitude`` [rad] (within the limit), thrust its band [N]."""
    _check_fin_angle(model, amplitude, "amplitude")
    u0 = model.u0
    lower, upper = model.input_lower.copy(), model.input_upper.copy()
    for j, c in enumerate(model.input_names):
        if c != "X_prop":
            lower[j], upper[j] = u0[j] - amplitude, u0[j] + amplitude
    return lower, upper


def standard_input(
    kind: str,
    model: Model,
    t,
    *,
    amplitude: float = math.radians(10.0),
    rng=None,
    min_hold: float = 1.0,
    max_hold: float = 5.0,
) -> np.ndarray:
    """Input of ``kind`` for ``model`` on the grid ``t`` [s] -> [N, m] [SI].

    Parameters
    ----------
    kind : {"aprbs", "prbs", "multisine", "3211", "zigzag"}
    model : Model
    t : array_like [N]
        Uniform time grid from 0 [s].
    amplitude : float
        Fin amplitude about neutral [rad] (default 10°).
    rng : None, int or Generator
        For ``"aprbs"`` only.
    min_hold, max_hold : float
        APRBS hold times [s].
    """
    if kind not in SIGNAL_KINDS:
        raise SignalError(f"kind: expected one of {SIGNAL_KINDS}, got {kind!r}")
    t, dt = _time_grid(t)
    lower, upper = channel_bounds(model, amplitude)
    centre, half = 0.5 * (lower + upper), 0.5 * (upper - lower)
    m = model.n_inputs
    if kind == "aprbs":
        return random_aprbs(t, lower, upper, min_hold, max_hold, rng=rng)
    if kind == "prbs":
        order = 7
        period = 2**order - 1
        cols = [
            prbs(t, order, 0.5, half[j], offset=centre[j], channels=1, shift=j * period // m)
            for j in range(m)
        ]
        return np.concatenate(cols, axis=1)
    if kind == "multisine":
        return multisine(t, lower, upper, f_min=1.0 / (t.size * dt), f_max=1.0)
    if kind == "3211":
        # 1 s per unit, shortened (to the grid) when the channels, one after another with a
        # 7-unit gap after 1 s of rest, would not fit in the record: 1 + (14 m - 7) w <= T.
        width = min(1.0, (t.size * dt - 1.0) / (14 * m - 7))
        width = max(dt, dt * math.floor(width / dt + 1e-9))
        return three_two_one_one(t, half, width, offset=centre)
    return zigzag(model, t, delta=amplitude, switch=math.radians(10.0))
