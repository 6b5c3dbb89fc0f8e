"""A handful of 6-DOF runs of the shipped robust design in a 0.3 m/s current flowing
north-east (0.3@45deg), the current (N, E, D) estimated with the 30 derivatives, beside the
fit that ignores it (``auv-excite evaluate … --current 0.3@45deg --current-estimate``).

Prints, per fit, how many runs converged and the scatter of (θ̂ − θ) / CRLB over all
derivatives of the converged runs: its median |·| (0.67 for a standard normal) and the
share inside ±1.96 (0.95).

    python studies/sixdof_current.py --runs 6 --seed 5
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from auv_excite.identification.evaluation import MonteCarloConfig, monte_carlo
from auv_excite.models.nuisances import Nuisances
from auv_excite.signals.designs import robust_design

FITS = {"current estimated": Nuisances(current="estimate"), "current ignored": None}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=6, help="Monte Carlo runs per fit")
    parser.add_argument("--seed", type=int, default=5, help="base seed")
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument("--speed", type=float, default=0.3, help="current speed [m/s]")
    args = parser.parse_args(argv)
    ned = (args.speed / math.sqrt(2), args.speed / math.sqrt(2), 0.0)  # toward 45° (NE)
    started = time.monotonic()
    for label, nuisances in FITS.items():
        config = MonteCarloConfig(runs=args.runs, seed=args.seed, current=ned, nuisances=nuisances)
        result = monte_carlo(str(robust_design("6dof")), config, workers=args.workers,
                             progress=False)  # fmt: skip
        z = np.array([
            (np.array(r.theta_hat) - r.theta_true) / np.array(r.crlb_std_true)
            for r in result.records if r.converged
        ])  # fmt: skip
        print(f"{label}: {result.converged} of {result.runs} converged "
              f"({time.monotonic() - started:.0f} s)")  # fmt: skip
        if z.size:
            worst = np.abs(z).max(axis=0)
            names = [p.name for p in result.parameters]
            top = ", ".join(f"{names[i]} {worst[i]:.3g}" for i in np.argsort(worst)[::-1][:4])
            inside = np.mean(np.abs(z) < 1.96)
            print(f"  |error| / CRLB: median {np.median(np.abs(z)):.3g}, max {worst.max():.3g}; "
                  f"share within 1.96: {inside:.3f}; largest: {top}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
