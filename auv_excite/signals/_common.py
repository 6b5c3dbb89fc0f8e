"""Helpers shared by the signal generators: time-grid checks, bounds, the rng rule.

Conventions (stated once, here): every generator samples its input on a uniform grid
``t = dt * arange(N)`` [s] and returns an array of shape ``[N, channels]`` in SI units
([rad] for fins, [N] for thrust). Sample ``u[i]`` is held over ``[t_i, t_{i+1})``
(zero-order hold), as in the profile format. Times given in seconds that are not on the
grid (switch times, hold times, bit periods, pulse widths) are snapped to it; each
generator says how.
"""

from __future__ import annotations

import math

import numpy as np

from auv_excite.core.errors import AuvExciteError
from auv_excite.core.rng import RandomStateError, as_generator

__all__ = ["SignalError", "time_grid"]

_GRID_RTOL = 1e-9

#: The most samples a time grid may have (10⁷: 5.8 days at dt = 0.05 s; [N, 5] inputs of
#: 400 MB). A longer record is almost surely a typo in the duration or the sample period.
MAX_SAMPLES = 10_000_000


class SignalError(AuvExciteError):
    """An argument of a signal generator is outside what the generator allows."""


def time_grid(duration: float, sample_period: float) -> np.ndarray:
    """The sample times ``t = dt * arange(N)`` [s] of a record, ``N = rint(duration / dt)``.

    Parameters
    ----------
    duration : float
        Record length T [s]; the last sample is at ``T - dt`` (the input is held over it).
    sample_period : float
        Sample period dt [s].

    Raises
    ------
    SignalError
        If ``dt`` is not positive and finite, or ``N`` is below 2 or above
        :data:`MAX_SAMPLES` (10⁷).
    """
    dt = float(sample_period)
    if not np.isfinite(dt) or dt <= 0:
        raise SignalError(f"sample_period: expected a positive finite time [s], got {dt}")
    n = _samples(duration, dt, "duration", minimum=2)
    if n > MAX_SAMPLES:
        raise SignalError(
            f"duration = {float(duration):.6g} s at dt = {dt:.6g} s is {n:.3g} samples; at most "
            f"{MAX_SAMPLES:.0e} samples are allowed (duration <= {MAX_SAMPLES * dt:.6g} s "
            "at this dt)"
        )
    return dt * np.arange(n)


def _as_rng(rng) -> np.random.Generator:
    """Normalise ``rng`` once (the package's one rule: :func:`auv_excite.core.rng.as_generator`),
    refusing a bad one with this module's :class:`SignalError`."""

    try:
        return as_generator(rng)
    except RandomStateError as e:
        raise SignalError(str(e)) from None


def _time_grid(t) -> tuple[np.ndarray, float]:
    """Check that ``t`` [s] is a uniform grid ``t0 + dt * arange(N)``; return ``(t, dt)``."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise SignalError(f"t: expected a 1-D time grid [s], got shape {t.shape}")
    if t.size < 2:
        raise SignalError(f"t: need at least 2 samples, got {t.size}")
    if not np.all(np.isfinite(t)):
        raise SignalError("t: contains NaN or infinite times")
    dt = (t[-1] - t[0]) / (t.size - 1)
    if not dt > 0:
        raise SignalError("t: times must be strictly increasing")
    ideal = t[0] + dt * np.arange(t.size)
    err = np.max(np.abs(t - ideal))
    if err > _GRID_RTOL * max(abs(t[-1]), dt) + 1e-12:
        raise SignalError(
            f"t: expected a uniform grid t0 + dt*arange(N) (dt = {dt:.6g} s), but a sample "
            f"is off it by {err:.3g} s"
        )
    return t, float(dt)


def _samples(duration: float, dt: float, name: str, *, minimum: int = 1) -> int:
    """Convert a duration [s] to a whole number of samples (nearest), at least ``minimum``."""
    duration = float(duration)
    if not np.isfinite(duration) or duration <= 0:
        raise SignalError(f"{name}: expected a positive finite duration [s], got {duration}")
    k = int(np.rint(duration / dt))
    if k < minimum:
        raise SignalError(
            f"{name} = {duration:.6g} s is shorter than {minimum} sample(s) of dt = {dt:.6g} s"
        )
    return k


def _per_channel(value, channels: int, name: str) -> np.ndarray:
    """Broadcast a scalar or per-channel value to shape ``[channels]`` (finite floats)."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim > 1:
        raise SignalError(f"{name}: expected a scalar or one value per channel, got {arr.shape}")
    if arr.ndim == 1 and arr.size not in (1, channels):
        raise SignalError(
            f"{name}: expected 1 or {channels} values (one per channel), got {arr.size}"
        )
    if not np.all(np.isfinite(arr)):
        raise SignalError(f"{name}: contains NaN or infinite values")
    return np.broadcast_to(arr.reshape(-1) if arr.ndim else arr, (channels,)).astype(float)


def _channel_count(channels, *values) -> int:
    """Number of channels from an explicit ``channels`` or the longest per-channel value."""
    sizes = {np.asarray(v).size for v in values if np.asarray(v).ndim == 1}
    sizes.discard(1)
    if len(sizes) > 1:
        raise SignalError(f"per-channel values disagree on the channel count: {sorted(sizes)}")
    implied = sizes.pop() if sizes else 1
    if channels is None:
        return implied
    channels = int(channels)
    if channels < 1:
        raise SignalError(f"channels: expected a positive integer, got {channels}")
    if implied not in (1, channels):
        raise SignalError(f"channels = {channels} but per-channel values have {implied} entries")
    return channels


def _bounds(lower, upper, channels) -> tuple[np.ndarray, np.ndarray, int]:
    """Validate per-channel bounds ``lower < upper`` [SI]; return them and the channel count."""
    m = _channel_count(channels, lower, upper)
    lo = _per_channel(lower, m, "lower")
    hi = _per_channel(upper, m, "upper")
    bad = np.flatnonzero(~(lo < hi))
    if bad.size:
        c = int(bad[0])
        raise SignalError(
            f"channel {c}: lower bound {lo[c]:.6g} must be below upper bound {hi[c]:.6g}"
        )
    return lo, hi, m


def _check_fin_angle(model, value: float, name: str) -> None:
    """Refuse a fin amplitude outside (0, the vehicle's actuator limit] [rad]."""
    limit = model.vehicle.value("delta_max")
    if not (0 < value <= limit + 1e-12):
        raise SignalError(
            f"{name}: expected a fin angle in (0, {limit:.4f}] rad "
            f"({math.degrees(limit):.1f} deg), got {value:.6g} rad ({math.degrees(value):.4g} deg)"
        )
