"""Square-pulse manoeuvres: the 3-2-1-1 and the doublet (1-1).

The 3-2-1-1 (Koehler 1977; Jategaonkar 2015 §2.7; Klein & Morelli 2006 §9.3) is
``+A`` for 3 pulse widths, ``-A`` for 2, ``+A`` for 1 and ``-A`` for 1 (7 widths in all);
the doublet is ``+A`` then ``-A``, one width each. The input sits at ``offset`` before and
after. With several channels the manoeuvres are played one channel after another,
separated by ``gap`` [s], so each axis is excited on its own (the usual flight-test
practice); ``u = offset`` on the other channels meanwhile.

The pulse width is rounded to the nearest whole number of samples (at least one), and the
start times to the nearest sample.
"""

from __future__ import annotations

import numpy as np

from auv_excite.signals._common import (
    SignalError,
    _channel_count,
    _per_channel,
    _samples,
    _time_grid,
)

__all__ = ["doublet", "pulse_sequence", "three_two_one_one"]


def pulse_sequence(
    t,
    pattern,
    amplitude,
    pulse_width: float,
    *,
    start: float = 1.0,
    gap: float | None = None,
    offset=0.0,
    channels: int | None = None,
) -> np.ndarray:
    """A sequence of square pulses ``offset + A * pattern[j]``, each one pulse width long.

    Parameters
    ----------
    t : array [N]
        Uniform time grid [s].
    pattern : sequence of float
        Pulse multipliers, e.g. ``(1, 1, 1, -1, -1, 1, -1)`` for the 3-2-1-1; each entry
        must lie in [-1, 1], so ``|u - offset| <= |amplitude|``.
    amplitude : float or array [channels]
        Pulse amplitude [SI: rad for fins, N for thrust]; a negative value flips the
        manoeuvre.
    pulse_width : float
        Width of one pulse [s].
    start : float
        Time the first channel's manoeuvre starts [s], measured from ``t[0]``.
    gap : float, optional
        Time between the end of one channel's manoeuvre and the start of the next [s];
        default one manoeuvre length.
    offset : float or array [channels]
        Value before, between and after the pulses [SI].
    channels : int, optional
        Number of channels when ``amplitude`` and ``offset`` are scalars.

    Returns
    -------
    u : array [N, channels]
        The sampled input [SI].
    """
    t, dt = _time_grid(t)
    pattern = np.asarray(pattern, dtype=float)
    if pattern.ndim != 1 or pattern.size == 0 or not np.all(np.abs(pattern) <= 1):
        raise SignalError("pattern: expected a non-empty 1-D sequence of values in [-1, 1]")
    m = _channel_count(channels, amplitude, offset)
    amp = _per_channel(amplitude, m, "amplitude")
    off = _per_channel(offset, m, "offset")
    k = _samples(pulse_width, dt, "pulse_width")
    length = k * pattern.size
    if not np.isfinite(start) or start < 0:
        raise SignalError(f"start: expected a non-negative time [s], got {start}")
    k0 = int(np.rint(start / dt))
    kgap = length if gap is None else (0 if gap == 0 else _samples(gap, dt, "gap"))
    end = k0 + m * length + (m - 1) * kgap
    if end > t.size:
        raise SignalError(
            f"the manoeuvre needs {end * dt:.6g} s from t[0] ({m} channel(s) of "
            f"{length * dt:.6g} s, start {k0 * dt:.6g} s, gap {kgap * dt:.6g} s) but the "
            f"record is {t.size * dt:.6g} s long"
        )
    u = np.tile(off, (t.size, 1))
    shape = np.repeat(pattern, k)
    for c in range(m):
        a = k0 + c * (length + kgap)
        u[a : a + length, c] += amp[c] * shape
    return u


_3211 = (1.0, 1.0, 1.0, -1.0, -1.0, 1.0, -1.0)
_DOUBLET = (1.0, -1.0)


def three_two_one_one(
    t,
    amplitude,
    pulse_width: float,
    *,
    start: float = 1.0,
    gap: float | None = None,
    offset=0.0,
    channels: int | None = None,
) -> np.ndarray:
    """The 3-2-1-1 manoeuvre (+3, -2, +1, -1 pulse widths), channels one after another.

    Parameters
    ----------
    t : array [N]
        Uniform time grid [s].
    amplitude : float or array [channels]
        Pulse amplitude [SI: rad for fins, N for thrust]; negative flips the sign.
    pulse_width : float
        Width of the shortest pulse [s]; the manoeuvre lasts ``7 * pulse_width``.
    start : float
        Start of the first channel's manoeuvre [s] from ``t[0]``.
    gap : float, optional
        Time between consecutive channels' manoeuvres [s]; default ``7 * pulse_width``.
    offset : float or array [channels]
        Value outside the pulses [SI].
    channels : int, optional
        Number of channels when ``amplitude`` and ``offset`` are scalars.

    Returns
    -------
    u : array [N, channels]
        The sampled input [SI].
    """
    return pulse_sequence(
        t, _3211, amplitude, pulse_width, start=start, gap=gap, offset=offset, channels=channels
    )


def doublet(
    t,
    amplitude,
    pulse_width: float,
    *,
    start: float = 1.0,
    gap: float | None = None,
    offset=0.0,
    channels: int | None = None,
) -> np.ndarray:
    """The doublet (+1, -1 pulse widths), channels one after another.

    Parameters
    ----------
    t : array [N]
        Uniform time grid [s].
    amplitude : float or array [channels]
        Pulse amplitude [SI: rad for fins, N for thrust]; negative flips the sign.
    pulse_width : float
        Width of each half [s].
    start : float
        Start of the first channel's doublet [s] from ``t[0]``.
    gap : float, optional
        Time between consecutive channels' doublets [s]; default ``2 * pulse_width``.
    offset : float or array [channels]
        Value outside the pulses [SI].
    channels : int, optional
        Number of channels when ``amplitude`` and ``offset`` are scalars.

    Returns
    -------
    u : array [N, channels]
        The sampled input [SI].
    """
    return pulse_sequence(
        t, _DOUBLET, amplitude, pulse_width, start=start, gap=gap, offset=offset, channels=channels
    )
