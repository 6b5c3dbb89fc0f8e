"""Measurement noise: white Gaussian per output channel at a signal-to-noise ratio.

MODEL.md §8: the paper says only "signal-to-noise ratio of 30". Here, per channel c,

    σ_c = RMS(y_c) / SNR_amplitude,   RMS(y_c) = sqrt(mean_i y_c(t_i)²)

over the noise-free output of the run (RMS about zero, not about the mean). SNR is an
amplitude ratio by default; ``snr_unit="db"`` takes decibels of power,
SNR_amplitude = 10^(dB/20). A floor keeps σ positive on a channel that is exactly zero.
The noise level is treated as known in the Fisher information (R does not depend on θ).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auv_excite.core.errors import AuvExciteError
from auv_excite.core.rng import as_generator

__all__ = ["NoiseModel", "add_noise", "as_generator"]


@dataclass(frozen=True)
class NoiseModel:
    """White Gaussian noise per channel at a signal-to-noise ratio.

    Parameters
    ----------
    snr : float
        Signal-to-noise ratio (> 0) [-, or dB with ``snr_unit="db"``]; default 30.
    snr_unit : {"amplitude", "db"}
        How ``snr`` is given.
    sigma_floor : float
        Smallest σ of any channel [output SI unit]; default 1e-9.
    """

    snr: float = 30.0
    snr_unit: str = "amplitude"
    sigma_floor: float = 1e-9

    def __post_init__(self):
        if self.snr_unit not in ("amplitude", "db"):
            raise AuvExciteError(f"snr_unit must be 'amplitude' or 'db', got {self.snr_unit!r}")
        if not np.isfinite(self.snr) or (self.snr_unit == "amplitude" and self.snr <= 0):
            raise AuvExciteError(f"snr must be a positive finite amplitude ratio, got {self.snr}")
        if not (np.isfinite(self.sigma_floor) and self.sigma_floor > 0):
            raise AuvExciteError(f"sigma_floor must be positive, got {self.sigma_floor}")

    @property
    def amplitude_ratio(self) -> float:
        """SNR as an amplitude ratio [-]."""
        return float(self.snr if self.snr_unit == "amplitude" else 10.0 ** (self.snr / 20.0))

    def sigma(self, y) -> np.ndarray:
        """σ per channel from the noise-free outputs ``y`` [..., N, ny] -> [..., ny]."""
        y = np.asarray(y, dtype=float)
        if y.ndim < 2:
            raise AuvExciteError(f"y must have shape [..., N, ny], got {y.shape}")
        rms = np.sqrt(np.mean(y**2, axis=-2))
        return np.maximum(rms / self.amplitude_ratio, self.sigma_floor)


def add_noise(y, sigma, rng=None) -> np.ndarray:
    """Measurements z = y + ν, ν ~ N(0, diag(σ²)) independent per sample and channel.

    Parameters
    ----------
    y : array_like [..., N, ny]
        Noise-free outputs [SI].
    sigma : array_like [..., ny]
        Standard deviation per channel [SI].
    rng : None, int, SeedSequence or Generator
        Source of randomness; a seed reproduces the noise exactly.
    """
    y = np.asarray(y, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    if sigma.shape[-1] != y.shape[-1]:
        raise AuvExciteError(
            f"sigma has {sigma.shape[-1]} channels but y has {y.shape[-1]} (shape {y.shape})"
        )
    if np.any(sigma < 0) or not np.all(np.isfinite(sigma)):
        raise AuvExciteError("sigma must be finite and non-negative")
    gen = as_generator(rng)
    return y + gen.standard_normal(y.shape) * sigma[..., None, :]
