"""Process noise on the shipped sway design: output error against filter error
(Jategaonkar 2015, ch. 5).

At three intensities of the band-limited sway force ``Y_w`` (corner 2 rad/s), given as
the ratio ρ of process-induced to measurement output variance (none 0, moderate 0.5,
strong 2; :mod:`auv_excite.models.process_noise`), the same runs (same seeds, so the same
data for both methods) are fitted by output error and by filter error (the force's
variance estimated with the derivatives, σ known). Prints per derivative the mean error
(bias), std/CRLB, 95 %-interval coverage and RMSE of each method, and checks the two
claims: filter error's coverage within 3 binomial standard errors of 95 % at every level,
and its RMSE no more than 10 % above output error's at ρ = 0.

With ``--sea`` the vehicle also starts at v = 0.15 m/s with a DVL offset of −2 mm/s and an
IMU offset of 4 mm/s² (the sea of ``studies/sway_nuisances.py``), and both methods
estimate v(0) and both offsets with the derivatives; the table then has their rows too.

    python studies/sway_process_noise.py --runs 200 --seed 5
    python studies/sway_process_noise.py --runs 200 --seed 7 --sea
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from auv_excite.identification.evaluation import MonteCarloConfig, monte_carlo
from auv_excite.models.nuisances import Nuisances
from auv_excite.models.process_noise import PROCESS_NOISE_LEVELS, ProcessNoise
from auv_excite.signals.designs import robust_design

METHODS = ("output-error", "filter-error")
SEA = {"sensor_bias": {"v": -0.002, "vdot": 0.004}, "initial_state": {"v": 0.15},
       "nuisances": Nuisances(bias={"v": "estimate", "vdot": "estimate"},
                              initial={"v": "estimate"})}  # fmt: skip


def rmse(result) -> np.ndarray:
    """RMSE of θ̂ − θ over the converged runs [SI]."""
    err = np.array([np.subtract(r.theta_hat, r.theta_true) for r in result.records
                    if r.converged])  # fmt: skip
    return np.sqrt(np.mean(err**2, axis=0))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=200, help="Monte Carlo runs per level")
    parser.add_argument("--seed", type=int, default=5, help="base seed")
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument("--cutoff", type=float, default=2.0, help="force corner [rad/s]")
    parser.add_argument("--sea", action="store_true",
                        help="offsets and a moving start, estimated by both methods")  # fmt: skip
    args = parser.parse_args(argv)

    profile = str(robust_design("sway"))
    se3 = 3 * math.sqrt(0.95 * 0.05 / args.runs)
    results = {}
    for level, ratio in PROCESS_NOISE_LEVELS.items():
        for method in METHODS:
            print(f"{level} (ratio {ratio:g}), {method}:", flush=True)
            config = MonteCarloConfig(
                runs=args.runs, seed=args.seed, method=method,
                process_noise=ProcessNoise(ratio=ratio, cutoff=args.cutoff),
                **(SEA if args.sea else {}),
            )  # fmt: skip
            results[level, method] = monte_carlo(profile, config, workers=args.workers)

    print(f"\nsway robust design, {args.runs} runs per level, seed {args.seed}, SNR 30, "
          f"force corner {args.cutoff:g} rad/s")  # fmt: skip
    print("| level (ρ) | derivative | method | bias | std/CRLB | cover95 % | RMSE |")
    print("|---|---|---|---|---|---|---|")
    ok = True
    for level, ratio in PROCESS_NOISE_LEVELS.items():
        errs = {m: rmse(results[level, m]) for m in METHODS}
        for j, name in enumerate(results[level, METHODS[0]].parameters):
            for method in METHODS:
                p = results[level, method].parameters[j]
                conv = results[level, method].converged
                print(f"| {level} ({ratio:g}) | {name.name} | {method} | {p.error_mean:.4g} | "
                      f"{p.std_over_crlb:.3f} | {100 * p.coverage_95:.1f} | "
                      f"{errs[method][j]:.4g} | ({conv} conv.)")  # fmt: skip
                if method == "filter-error" and abs(p.coverage_95 - 0.95) > se3:
                    ok = False
                    print(f"  FAIL: coverage outside 95 ± {100 * se3:.1f} %")
            if ratio == 0 and errs["filter-error"][j] > 1.1 * errs["output-error"][j]:
                ok = False
                print("  FAIL: filter-error RMSE more than 10 % above output-error's")
        for j, name in enumerate(results[level, METHODS[0]].nuisances):
            for method in METHODS:
                p = results[level, method].nuisances[j]
                print(f"| {level} ({ratio:g}) | {name.name} | {method} | {p.error_mean:.4g} | "
                      f"{p.std_over_crlb:.3f} | {100 * p.coverage_95:.1f} | — | "
                      "(nuisance)")  # fmt: skip
    print(
        f"\nfilter-error coverage within 95 ± {100 * se3:.1f} % (3 binomial SE) at every "
        f"level and RMSE within 10 % of output-error's at ρ = 0: {'yes' if ok else 'NO'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
