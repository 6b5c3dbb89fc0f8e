"""Benchmark of the filter-error method against output error on the same sway data.

Prints, in one run: the one-off compile of each method's first fit, then the median wall
time of ``--repeats`` fits of the shipped sway design (60 s at 20 Hz) under process noise
(ratio ``--ratio``, corner 2 rad/s, σ known) by output error (the baseline) and by filter
error, and their ratio.

    python bench/bench_filter_error.py [--ratio 0.5] [--repeats 10]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from auv_excite.identification.estimation import estimate
from auv_excite.models.noise import NoiseModel, add_noise
from auv_excite.models.process_noise import ProcessNoise, force_sequence, simulate_forced
from auv_excite.models.simulation import simulate
from auv_excite.signals.designs import robust_design
from auv_excite.signals.profiles import load_profile


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ratio", type=float, default=0.5, help="process noise ratio [-]")
    parser.add_argument("--repeats", type=int, default=10, help="fits per method")
    args = parser.parse_args(argv)

    profile = load_profile(robust_design("sway"))
    model, dt = profile.build_model(), float(profile.sample_period)
    u = np.asarray(profile.u, dtype=float)
    sigma = NoiseModel().sigma(simulate(model, u, dt).y)
    process = ProcessNoise(ratio=args.ratio)
    q = process.force_std(model, dt, model.theta_nominal, sigma, len(u))
    data = []
    for seed in range(args.repeats + 1):
        rng = np.random.default_rng(seed)
        w = force_sequence(model, len(u), dt, q, process.cutoff, rng)
        data.append(add_noise(simulate_forced(model, u, dt, w).y, sigma, rng))
    times = {}
    for method in ("output-error", "filter-error"):
        start = time.perf_counter()
        estimate(model, u, data[0], dt, sigma=sigma, method=method)
        first = time.perf_counter() - start
        runs = []
        for z in data[1:]:
            start = time.perf_counter()
            res = estimate(model, u, z, dt, sigma=sigma, method=method)
            runs.append(time.perf_counter() - start)
            assert res.converged, res.message
        times[method] = float(np.median(runs))
        print(f"{method}: first fit {first:.2f} s (with compile), median of {args.repeats} "
              f"fits {1e3 * times[method]:.1f} ms")  # fmt: skip
    ratio = times["filter-error"] / times["output-error"]
    print(f"filter error / output error: {ratio:.1f}x per fit")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
