"""Amplitude-modulated pseudo-random binary sequences (APRBS), Nouri & Valadi 2017 Eq. 13.

    u(t) = u0 + sum_i (a_i - a_{i-1}) h(t - t_i),   a_{-1} = 0,   h = unit step

so ``u = u0 + a_i`` on ``[t_i, t_{i+1})`` and ``u = u0`` before ``t_0``. The design
variables Xi = (a_i, t_i) are what the robust designer optimises; several inputs are
designed together, one APRBS per channel, each with its own switch times.

Sampling: the input is sampled on ``t = dt * arange(N)`` and each switch time is snapped
to the nearest sample, ``k_i = rint((t_i - t[0]) / dt)`` (ties to even), so the sampled
input takes level ``a_i`` from sample ``k_i`` on. Two switches that snap to the same
sample leave only the later level. The Fisher information is that of the sampled input.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from auv_excite.signals._common import SignalError, _as_rng, _bounds, _per_channel, _time_grid

__all__ = ["AprbsSchedule", "aprbs_from_levels", "random_aprbs", "random_aprbs_schedule"]


def _ragged(values, name: str) -> tuple[np.ndarray, ...]:
    """A 1-D array (one channel), a 2-D array [channels, n] or a list of 1-D arrays."""
    if isinstance(values, np.ndarray):
        if values.ndim == 1:
            rows = (values.astype(float),)
        elif values.ndim == 2:
            rows = tuple(np.asarray(r, dtype=float) for r in values)
        else:
            raise SignalError(f"{name}: expected 1-D or 2-D values, got shape {values.shape}")
    elif isinstance(values, (Sequence, tuple)) and not isinstance(values, str):
        if all(np.ndim(v) == 0 for v in values):
            rows = (np.asarray(values, dtype=float),)
        else:
            rows = tuple(np.asarray(r, dtype=float) for r in values)
    else:
        raise SignalError(f"{name}: expected a sequence of numbers or one per channel")
    for c, r in enumerate(rows):
        if r.ndim != 1:
            raise SignalError(f"{name}[{c}]: expected a 1-D sequence, got shape {r.shape}")
        if r.size == 0:
            raise SignalError(f"{name}[{c}]: needs at least one value")
        if not np.all(np.isfinite(r)):
            raise SignalError(f"{name}[{c}]: contains NaN or infinite values")
    if not rows:
        raise SignalError(f"{name}: needs at least one channel")
    return rows


@dataclass(frozen=True)
class AprbsSchedule:
    """Levels and switch times of a multi-channel APRBS (Eq. 13).

    Attributes
    ----------
    levels : tuple of 1-D arrays
        Per channel, the levels ``a_0 .. a_n`` [SI: rad for fins, N for thrust], relative
        to ``u0`` (absolute when ``u0 = 0``).
    switch_times : tuple of 1-D arrays
        Per channel, the times ``t_0 <= t_1 <= ... <= t_n`` [s] at which each level starts.
    u0 : 1-D array
        Per channel, the neutral input [SI] held before ``t_0`` and added to every level.
    """

    levels: tuple
    switch_times: tuple
    u0: np.ndarray

    def __post_init__(self):
        levels = _ragged(self.levels, "levels")
        times = _ragged(self.switch_times, "switch_times")
        if len(levels) != len(times):
            raise SignalError(
                f"levels has {len(levels)} channel(s) but switch_times has {len(times)}"
            )
        for c, (a, s) in enumerate(zip(levels, times, strict=True)):
            if a.size != s.size:
                raise SignalError(
                    f"channel {c}: {a.size} level(s) but {s.size} switch time(s); "
                    "each level a_i needs its start time t_i"
                )
            if np.any(np.diff(s) < 0):
                i = int(np.flatnonzero(np.diff(s) < 0)[0])
                raise SignalError(
                    f"channel {c}: switch times must be non-decreasing, but "
                    f"t[{i + 1}] = {s[i + 1]:.6g} s < t[{i}] = {s[i]:.6g} s"
                )
        object.__setattr__(self, "levels", levels)
        object.__setattr__(self, "switch_times", times)
        object.__setattr__(self, "u0", _per_channel(self.u0, len(levels), "u0"))

    @property
    def channels(self) -> int:
        """Number of input channels."""
        return len(self.levels)

    def sample(self, t) -> np.ndarray:
        """The input on the grid ``t`` [s], shape ``[N, channels]`` [SI]; switches snapped.

        Parameters
        ----------
        t : array [N]
            Uniform time grid [s].
        """
        t, dt = _time_grid(t)
        n = t.size
        u = np.empty((n, self.channels))
        for c, (a, s) in enumerate(zip(self.levels, self.switch_times, strict=True)):
            k = np.rint((s - t[0]) / dt).astype(np.int64)
            # The level in force at sample j is the last a_i with k_i <= j.
            idx = np.searchsorted(k, np.arange(n), side="right") - 1
            u[:, c] = self.u0[c] + np.where(idx >= 0, a[np.maximum(idx, 0)], 0.0)
        return u

    def to_dict(self) -> dict:
        """JSON-able form, as the profile file's optional ``"aprbs"`` entry stores it."""
        return {
            "levels": [a.tolist() for a in self.levels],
            "switch_times": [s.tolist() for s in self.switch_times],
            "u0": self.u0.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> AprbsSchedule:
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(data["levels"], data["switch_times"], data.get("u0", 0.0))
        except KeyError as exc:
            raise SignalError(f"APRBS entry lacks the key {exc.args[0]!r}") from None


def aprbs_from_levels(levels, switch_times, t, *, u0=0.0) -> np.ndarray:
    """Sample an APRBS given its levels and switch times (Eq. 13).

    Each switch time is snapped to the nearest sample of ``t``; the input holds ``u0 + a_i``
    from that sample until the next switch and ``u0`` before the first one.

    Parameters
    ----------
    levels : array [n] (one channel), array [channels, n] or list of 1-D arrays
        Levels ``a_i`` [SI: rad for fins, N for thrust], relative to ``u0``.
    switch_times : same layout as ``levels``
        Start time ``t_i`` [s] of each level, non-decreasing per channel.
    t : array [N]
        Uniform time grid [s], ``dt * arange(N)``.
    u0 : float or array [channels]
        Neutral input [SI]; default 0.

    Returns
    -------
    u : array [N, channels]
        The sampled input [SI].
    """
    return AprbsSchedule(levels, switch_times, u0).sample(t)


def _hold_samples(min_hold, max_hold, dt) -> tuple[int, int]:
    """Hold-time band [s] as whole samples: ``ceil(min_hold/dt)`` to ``floor(max_hold/dt)``."""
    min_hold = float(min_hold)
    if not np.isfinite(min_hold) or min_hold <= 0:
        raise SignalError(f"min_hold: expected a positive finite time [s], got {min_hold}")
    kmin = max(1, int(np.ceil(min_hold / dt - 1e-9)))
    if max_hold is None:
        return kmin, 3 * kmin
    max_hold = float(max_hold)
    if not np.isfinite(max_hold) or max_hold < min_hold:
        raise SignalError(
            f"max_hold = {max_hold:.6g} s must be finite and at least min_hold = {min_hold:.6g} s"
        )
    kmax = int(np.floor(max_hold / dt + 1e-9))
    if kmax < kmin:
        raise SignalError(
            f"no whole number of samples (dt = {dt:.6g} s) lies in the hold band "
            f"[{min_hold:.6g}, {max_hold:.6g}] s"
        )
    return kmin, kmax


def random_aprbs_schedule(
    t,
    lower,
    upper,
    min_hold: float,
    max_hold: float | None = None,
    *,
    channels: int | None = None,
    rng=None,
) -> AprbsSchedule:
    """Draw a random APRBS: levels uniform in ``[lower, upper]``, hold times in a band.

    Per channel, hold times are drawn as whole numbers of samples uniformly in
    ``[ceil(min_hold/dt), floor(max_hold/dt)]``, so every interval between two switches is
    at least ``min_hold`` and at most ``max_hold`` on the sample grid. The first level
    starts at ``t[0]``; the last level is cut by the end of the record (it ends no
    switch, so it may be shorter than ``min_hold``). Channels switch independently.

    Parameters
    ----------
    t : array [N]
        Uniform time grid [s].
    lower, upper : float or array [channels]
        Input bounds [SI: rad for fins, N for thrust]; levels are absolute (``u0 = 0``).
    min_hold : float
        Minimum time between switches [s] (at least one sample).
    max_hold : float, optional
        Maximum time between switches [s]; default ``3 * min_hold``.
    channels : int, optional
        Number of channels when ``lower`` and ``upper`` are scalars; default 1.
    rng : None, int, numpy SeedSequence or numpy Generator
        Randomness; an int seed reproduces the signal bit for bit.
    """
    t, dt = _time_grid(t)
    lo, hi, m = _bounds(lower, upper, channels)
    kmin, kmax = _hold_samples(min_hold, max_hold, dt)
    gen = _as_rng(rng)
    n = t.size
    levels, times = [], []
    for c in range(m):
        # Enough holds to cover the record even if all are as short as possible.
        holds = gen.integers(kmin, kmax + 1, size=n // kmin + 1)
        starts = np.concatenate([[0], np.cumsum(holds)])
        starts = starts[starts < n]
        levels.append(gen.uniform(lo[c], hi[c], size=starts.size))
        times.append(t[0] + dt * starts)
    return AprbsSchedule(tuple(levels), tuple(times), np.zeros(m))


def random_aprbs(
    t,
    lower,
    upper,
    min_hold: float,
    max_hold: float | None = None,
    *,
    channels: int | None = None,
    rng=None,
) -> np.ndarray:
    """Sampled random APRBS, shape ``[N, channels]`` [SI]; see :func:`random_aprbs_schedule`.

    Parameters
    ----------
    t : array [N]
        Uniform time grid [s].
    lower, upper : float or array [channels]
        Input bounds [SI: rad for fins, N for thrust].
    min_hold : float
        Minimum time between switches [s].
    max_hold : float, optional
        Maximum time between switches [s]; default ``3 * min_hold``.
    channels : int, optional
        Number of channels when the bounds are scalars.
    rng : None, int, numpy SeedSequence or numpy Generator
        Randomness; an int seed reproduces the signal bit for bit.
    """
    schedule = random_aprbs_schedule(
        t, lower, upper, min_hold, max_hold, channels=channels, rng=rng
    )
    return schedule.sample(t)
