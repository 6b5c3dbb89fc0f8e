"""Pseudo-random binary sequences from maximum-length linear feedback shift registers.

An order-n Fibonacci LFSR with the feedback taps of a primitive polynomial over GF(2)
runs through all 2^n - 1 non-zero states, so its output bit has period 2^n - 1 (an
m-sequence, Ljung 1999 §13.3; taps from Xilinx XAPP052, Table 3). The bits are mapped
to ``offset +/- amplitude`` and each bit is held for one bit period.

Several channels use the same m-sequence cyclically shifted by ``period // channels``
bits; shifted m-sequences have a two-valued periodic cross-correlation (-1/P of the
power), so over whole periods the channels are nearly uncorrelated.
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

__all__ = ["MLS_TAPS", "mls", "prbs"]

# Feedback taps (1-based register stages) of a primitive polynomial for each order
# (Xilinx XAPP052, "Efficient shift registers, LFSR counters, and long pseudo-random
# sequence generators", Table 3). Each set is checked for period 2^n - 1 in the tests.
MLS_TAPS: dict[int, tuple[int, ...]] = {
    2: (2, 1),
    3: (3, 2),
    4: (4, 3),
    5: (5, 3),
    6: (6, 5),
    7: (7, 6),
    8: (8, 6, 5, 4),
    9: (9, 5),
    10: (10, 7),
    11: (11, 9),
    12: (12, 6, 4, 1),
    13: (13, 4, 3, 1),
    14: (14, 5, 3, 1),
    15: (15, 14),
    16: (16, 15, 13, 4),
    17: (17, 14),
    18: (18, 11),
    19: (19, 6, 2, 1),
    20: (20, 17),
}


def mls(order: int) -> np.ndarray:
    """One period of the maximum-length sequence of the given order, as bits 0/1.

    Parameters
    ----------
    order : int
        Register length n, 2 to 20; the period is ``2**n - 1`` bits.

    Returns
    -------
    bits : array [2**n - 1] of int8
        The output bit of the register, started from the all-ones state.
    """
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise SignalError(f"order: expected an integer, got {order!r}")
    order = int(order)
    if order not in MLS_TAPS:
        raise SignalError(f"order: expected {min(MLS_TAPS)} to {max(MLS_TAPS)}, got {order}")
    # Fibonacci form: output the low bit, feed back the XOR of the tapped stages into the
    # high bit. Stage ``tap`` (1-based from the output end's far side) is bit ``n - tap``.
    shifts = [order - tap for tap in MLS_TAPS[order]]
    period = (1 << order) - 1
    state = period  # all ones; any non-zero state gives a cyclic shift of the sequence
    out = np.empty(period, dtype=np.int8)
    for i in range(period):
        out[i] = state & 1
        fb = 0
        for s in shifts:
            fb ^= state >> s
        state = (state >> 1) | ((fb & 1) << (order - 1))
    return out


def prbs(
    t,
    order: int,
    bit_period: float,
    amplitude,
    *,
    offset=0.0,
    channels: int | None = None,
    shift: int | None = None,
) -> np.ndarray:
    """A PRBS input ``offset +/- amplitude`` from an order-n m-sequence, repeated as needed.

    The bit period is rounded to the nearest whole number of samples (at least one);
    bit ``b`` of the sequence is held from sample ``b * k`` to ``(b + 1) * k - 1``, where
    ``k = rint(bit_period / dt)``. A bit 1 gives ``offset + amplitude``.

    Parameters
    ----------
    t : array [N]
        Uniform time grid [s].
    order : int
        Register length n (2 to 20); the sequence period is ``(2**n - 1) * k`` samples.
    bit_period : float
        Time each bit is held [s].
    amplitude : float or array [channels]
        Half the peak-to-peak swing [SI: rad for fins, N for thrust], positive.
    offset : float or array [channels]
        Centre value [SI]; default 0.
    channels : int, optional
        Number of channels when ``amplitude`` and ``offset`` are scalars; default 1.
    shift : int, optional
        Cyclic shift [bits] between consecutive channels; default ``period // channels``.

    Returns
    -------
    u : array [N, channels]
        The sampled input [SI].
    """
    t, dt = _time_grid(t)
    m = _channel_count(channels, amplitude, offset)
    amp = _per_channel(amplitude, m, "amplitude")
    off = _per_channel(offset, m, "offset")
    if np.any(amp <= 0):
        raise SignalError(f"amplitude: expected positive values, got {amp.tolist()}")
    k = _samples(bit_period, dt, "bit_period")
    bits = mls(order)
    period = bits.size
    if shift is None:
        shift = period // m
    shift = int(shift)
    if m > 1 and shift % period == 0:
        raise SignalError(
            f"shift = {shift} bits makes every channel identical (the period is {period} bits)"
        )
    bit_index = np.arange(t.size) // k
    u = np.empty((t.size, m))
    for c in range(m):
        b = bits[(bit_index + c * shift) % period]
        u[:, c] = off[c] + amp[c] * (2.0 * b - 1.0)
    return u
