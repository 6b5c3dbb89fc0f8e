"""How the shipped sway designs break |v̇| ≤ 0.05 m/s² under the ±25 % prior, when they do.

    .venv/bin/python studies/sway_envelope_breaches.py [--draws 1000] [--seed 0]

For prior draws θ and one noise draw each (SNR 30 on the run's own RMS, the Monte Carlo's
convention), the share of draws whose *measured* v̇ stays inside the bound, and for the
others: the longest run of consecutive samples outside it, the samples outside per draw,
and the peak |v̇| over the bound. The player's envelope guard aborts a trial only after
``envelope_samples`` (default 2) consecutive samples outside its limit, so this says whether
a breach of the design's constraint would stop the trial at all. Not a timing.
"""

from __future__ import annotations

import numpy as np
from _sway_prior import sway_design, sway_prior_draws  # a sibling module (see its docstring)

from auv_excite.reproduce.report import measured_vdot

BOUND = 0.05  # [m/s²], the designs' constraint on v̇


def longest_run(over: np.ndarray) -> np.ndarray:
    """Longest run of True along the last axis [-], per row."""
    best = np.zeros(over.shape[0], dtype=int)
    cur = np.zeros(over.shape[0], dtype=int)
    for col in over.T:
        cur = np.where(col, cur + 1, 0)
        best = np.maximum(best, cur)
    return best


def main() -> None:
    a, m, th = sway_prior_draws(__doc__)
    print(f"{a.draws} prior draws (±25 %), measured v̇ at SNR 30 (own RMS), bound {BOUND} m/s²")
    print(f"{'design':<8} {'kept':>6} {'longest run outside [samples]':>30} "
          f"{'outside/draw':>12} {'peak/bound p50 p99 max':>24}")  # fmt: skip
    for k in ("optimal", "robust", "minimax"):
        u = np.asarray(sway_design(k)[0].u, dtype=float)
        noise = np.random.default_rng([a.seed, 1]).standard_normal((a.draws, u.shape[0]))
        z = measured_vdot(m, u, th, noise)  # as the Monte Carlo measures it
        over = np.abs(z) > BOUND
        hit = over.any(axis=1)
        runs = np.bincount(longest_run(over[hit]), minlength=3)[1:] if hit.any() else []
        per = float(np.median(over[hit].sum(axis=1))) if hit.any() else 0.0
        peak = np.abs(z[hit]).max(axis=1) / BOUND if hit.any() else np.array([np.nan])
        q = np.percentile(peak, [50, 99, 100])
        runs_txt = ", ".join(f"{n}×{i + 1}" for i, n in enumerate(runs) if n) or "-"
        print(f"{k:<8} {100 * (1 - hit.mean()):>5.1f}% {runs_txt:>30} {per:>12.0f} "
              f"{q[0]:>8.3f} {q[1]:>7.3f} {q[2]:>7.3f}")  # fmt: skip


if __name__ == "__main__":
    main()
