"""Orthogonal multi-sine inputs with Schroeder phases (as SIDPAC's ``mkmsswp``).

Morelli 2003 ("Multiple input design for real-time parameter estimation in the frequency
domain", IFAC SYSID) and Klein & Morelli 2006 §9.4: with record length ``T = N * dt`` [s],
the harmonics ``f_k = k / T`` [Hz] inside the band are dealt out to the channels in turn
(channel c gets harmonics ``k_c, k_c + m, k_c + 2m, ...``), so no two channels share a
frequency. Sampled sinusoids of distinct harmonics of ``1/T`` (below Nyquist) are exactly
orthogonal over the ``N`` samples, and so are the channels: ``sum_i u_a[i] u_b[i] = 0``
about their centres, for every pair ``a != b``.

Each channel is ``sum_k A cos(2 pi f_k t + phi_k)`` with equal power per harmonic and
Schroeder's phases ``phi_k = -pi j (j - 1) / M`` (j = 1..M, the channel's M harmonics;
Schroeder 1970), which keep the relative peak factor low. As in ``mkmsswp`` the time
origin of each channel is then moved to a zero crossing (by phase shifts of its own
harmonics, which keeps orthogonality), so each input starts near its centre, and the
channel is scaled so its peak is exactly at the nearer bound.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq

from auv_excite.signals._common import SignalError, _bounds, _time_grid

__all__ = ["multisine", "multisine_harmonics"]


def multisine_harmonics(n_samples: int, dt: float, f_min: float, f_max: float, channels: int):
    """Harmonic indices ``k`` (``f_k = k / (n_samples * dt)``) dealt to each channel.

    Parameters
    ----------
    n_samples : int
        Record length N [samples].
    dt : float
        Sample period [s].
    f_min, f_max : float
        Band edges [Hz]; harmonics with ``f_min <= f_k <= f_max`` and ``0 < f_k < 1/(2 dt)``
        are used.
    channels : int
        Number of channels m.

    Returns
    -------
    list of m integer arrays
        Channel c gets ``k_all[c::m]``.
    """
    T = n_samples * dt
    f_min, f_max = float(f_min), float(f_max)
    if not (np.isfinite(f_min) and np.isfinite(f_max) and 0 <= f_min <= f_max):
        raise SignalError(f"band: expected 0 <= f_min <= f_max [Hz], got [{f_min}, {f_max}]")
    k_lo = max(1, int(np.ceil(f_min * T - 1e-9)))
    # Strictly below Nyquist: a harmonic at exactly 1/(2 dt) is not a sinusoid on the grid.
    k_hi = min(int(np.floor(f_max * T + 1e-9)), (n_samples - 1) // 2)
    k_all = np.arange(k_lo, k_hi + 1)
    if k_all.size < channels:
        raise SignalError(
            f"band [{f_min:.6g}, {f_max:.6g}] Hz holds {k_all.size} harmonic(s) of 1/T = "
            f"{1 / T:.6g} Hz below Nyquist {0.5 / dt:.6g} Hz; {channels} channel(s) need at "
            "least one each (widen the band or lengthen the record)"
        )
    return [k_all[c::channels] for c in range(channels)]


def _channel_signal(t: np.ndarray, T: float, k: np.ndarray, start_at_zero: bool) -> np.ndarray:
    M = k.size
    j = np.arange(1, M + 1)
    phi = -np.pi * j * (j - 1) / M
    w = 2 * np.pi * k / T

    def s(tt):
        return np.cos(np.multiply.outer(tt, w) + phi).sum(axis=-1)

    tt = t - t[0]
    if start_at_zero:
        y = s(tt)
        sign_change = np.flatnonzero(np.signbit(y[:-1]) != np.signbit(y[1:]))
        if y[0] != 0 and sign_change.size:
            i = int(sign_change[0])
            tau = brentq(lambda x: float(s(np.asarray(x))), tt[i], tt[i + 1], xtol=1e-14)
            phi = phi + w * tau
    return np.cos(np.multiply.outer(tt, w) + phi).sum(axis=-1)


def multisine(
    t,
    lower,
    upper,
    *,
    f_min: float,
    f_max: float,
    channels: int | None = None,
    start_at_zero: bool = True,
) -> np.ndarray:
    """Mutually orthogonal Schroeder-phased multi-sines, scaled to the bounds.

    Channel c is centred at ``(lower + upper) / 2`` and scaled so that its largest
    sampled excursion reaches the bound exactly (equal-power harmonics, so the spectrum is
    flat over the channel's harmonics). Without ``start_at_zero`` the phases are pure
    Schroeder phases.

    Parameters
    ----------
    t : array [N]
        Uniform time grid [s]; the harmonics are of ``1 / (N dt)``.
    lower, upper : float or array [channels]
        Input bounds [SI: rad for fins, N for thrust].
    f_min, f_max : float
        Excitation band [Hz].
    channels : int, optional
        Number of channels when the bounds are scalars; default 1.
    start_at_zero : bool
        Move each channel's time origin to a zero crossing (as ``mkmsswp``), so that
        ``u[0]`` is at the centre to within the root finder's tolerance.

    Returns
    -------
    u : array [N, channels]
        The sampled input [SI].
    """
    t, dt = _time_grid(t)
    lo, hi, m = _bounds(lower, upper, channels)
    n = t.size
    T = n * dt
    ks = multisine_harmonics(n, dt, f_min, f_max, m)
    u = np.empty((n, m))
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    for c in range(m):
        s = _channel_signal(t, T, ks[c], start_at_zero)
        u[:, c] = centre[c] + half[c] * s / np.max(np.abs(s))
    return u
