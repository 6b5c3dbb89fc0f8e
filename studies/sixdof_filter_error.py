"""One 6-DOF fit under process noise: output error against filter error.

The first ``--seconds`` of the shipped 6-DOF design, at nominal, SNR 30, with random forces
and moments at a process-to-measurement output variance ratio ``--ratio`` (corner 2 rad/s,
:mod:`auv_excite.models.process_noise`); prints each method's normalised errors
(θ̂ − θ) / CRLB(θ̂) of the 30 derivatives and the force variance estimate. The filter-error
code is the sway model's; this shows it runs on the 6-DOF model, not that its intervals
are honest there (that needs a Monte Carlo campaign).

    python studies/sixdof_filter_error.py --seconds 20 --ratio 0.5 --seed 0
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
    parser.add_argument("--seconds", type=float, default=20.0, help="length of the run [s]")
    parser.add_argument("--ratio", type=float, default=0.5, help="process noise ratio [-]")
    parser.add_argument("--seed", type=int, default=0, help="seed of forces and noise")
    args = parser.parse_args(argv)

    profile = load_profile(robust_design("6dof"))
    model, dt = profile.build_model(), float(profile.sample_period)
    u = np.asarray(profile.u, dtype=float)[: int(round(args.seconds / dt))]
    sigma = NoiseModel().sigma(simulate(model, u, dt).y)
    process = ProcessNoise(ratio=args.ratio)
    q = process.force_std(model, dt, model.theta_nominal, sigma, len(u))
    rng = np.random.default_rng(args.seed)
    w = force_sequence(model, len(u), dt, q, process.cutoff, rng)
    z = add_noise(simulate_forced(model, u, dt, w).y, sigma, rng)
    for method in ("output-error", "filter-error"):
        print(f"{method}: fitting ...", flush=True)
        start = time.perf_counter()
        res = estimate(model, u, z, dt, sigma=sigma, method=method)
        took = time.perf_counter() - start
        zs = (res.theta - model.theta_nominal) / res.crlb_std
        print(f"{method}: converged {res.converged} ({res.message}) in {took:.0f} s; "
              f"max |normalised error| {np.max(np.abs(zs)):.2f}")  # fmt: skip
        print("  " + " ".join(f"{n}={v:+.2f}" for n, v in zip(model.parameter_names, zs,
                                                               strict=True)))  # fmt: skip
        if method == "filter-error":
            print(f"  force variance {res.nuisances[0]:.4g} ± {res.nuisance_crlb_std[0]:.2g} "
                  f"N² (true {q * q:.4g})")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
