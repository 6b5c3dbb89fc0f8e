"""Benchmarks of the output-error estimator and the Monte Carlo evaluation.

Prints, in one run, with a baseline measured in the same run:

- one sway fit (60 s at 20 Hz, 3 parameters) with the exact jacfwd Jacobian, and the same
  fit with scipy's finite-difference Jacobian ('2-point');
- one 6-DOF fit (60 s at 20 Hz, 30 parameters, 5-input APRBS), compile time apart, and
  the same with the finite-difference Jacobian (``--fd6`` to include; slow);
- a 1000-run sway Monte Carlo at nominal on ``--workers`` processes (spawn), wall time
  with start-up, against the per-run cost of one process measured on ``--serial-runs``;
- with ``--sixdof-runs N``: an N-run 6-DOF Monte Carlo at nominal, each parameter's
  std / CRLB and the count within +-25 % (target: N = 200, at least 27 of 30).

Targets: sway 1000-run Monte Carlo < 60 s on 2 cores; one 6-DOF fit < 30 s.

    python bench/bench_estimation.py [--runs 1000] [--workers 2] [--sixdof-runs 200]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.optimize import least_squares

from auv_excite.identification.estimation import estimate
from auv_excite.identification.evaluation import (
    Experiment,
    MonteCarloConfig,
    format_result,
    monte_carlo,
)
from auv_excite.models import build_model
from auv_excite.models.simulation import simulate
from auv_excite.signals import random_aprbs, time_grid

DT = 0.05
DEG = np.pi / 180
SIX_DOF_CHANNELS = ("delta_rT", "delta_rB", "delta_sR", "delta_sL", "X_prop")


def sway_case():
    model = build_model("sway")
    u = random_aprbs(time_grid(60.0, DT), -10 * DEG, 10 * DEG, 1.0, 4.0, rng=7)
    return model, u


def six_dof_case():
    model = build_model("6dof", channels=SIX_DOF_CHANNELS)
    mid = 0.5 * (model.input_lower + model.input_upper)
    half = 0.5 * (model.input_upper - model.input_lower)
    u = random_aprbs(time_grid(60.0, DT), mid - 0.5 * half, mid + 0.5 * half, 1.0, 4.0, rng=0)
    return model, u


def noisy(model, u, seed):
    y = simulate(model, u, DT).y
    sigma = np.sqrt(np.mean(y**2, axis=0)) / 30.0
    return y + sigma * np.random.default_rng(seed).standard_normal(y.shape), sigma


def fd_fit(model, u, z, sigma, theta0):
    """The same output-error fit with scipy's finite-difference Jacobian (baseline)."""
    scale = np.abs(model.theta_nominal)

    def res(x):
        return ((simulate(model, u, DT, x * scale).y - z) / sigma).ravel()

    return least_squares(
        res, theta0 / scale, method="lm", jac="2-point", ftol=1e-10, xtol=1e-10, gtol=1e-10
    )


def timed(fn, repeat=1):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def bench_fit(name, model, u, repeat, with_fd):
    z, sigma = noisy(model, u, 1)
    theta0 = 1.1 * model.theta_nominal
    t_first, _ = timed(lambda: estimate(model, u, z, DT, theta0=theta0, sigma=sigma))
    t_fit, res = timed(lambda: estimate(model, u, z, DT, theta0=theta0, sigma=sigma), repeat)
    out = {
        "first_fit_s (includes compile)": t_first,
        "fit_s": t_fit,
        "nfev": res.nfev,
        "njev": res.njev,
        "converged": res.converged,
    }
    line = (
        f"{name} fit: {1e3 * t_fit:9.1f} ms  ({res.nfev} evaluations, {res.njev} Jacobians, "
        f"converged={res.converged}); first call with compile {t_first:.1f} s"
    )
    if with_fd:
        fd_fit(model, u, z, sigma, theta0)  # warm the simulator
        t_fd, sol = timed(lambda: fd_fit(model, u, z, sigma, theta0), max(1, repeat // 2))
        out["fd_fit_s"] = t_fd
        out["fd_over_exact"] = t_fd / t_fit
        line += f"\n{'':>{len(name)}}  finite-difference Jacobian: {1e3 * t_fd:9.1f} ms "
        line += f"({sol.nfev} evaluations); time FD / exact = {t_fd / t_fit:.2f}"
    print(line, flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000, help="sway Monte Carlo runs (1000)")
    ap.add_argument("--workers", type=int, default=2, help="processes (2)")
    ap.add_argument("--serial-runs", type=int, default=100, help="runs of the 1-process baseline")
    ap.add_argument("--sixdof-runs", type=int, default=0, help="6-DOF Monte Carlo runs (0: skip)")
    ap.add_argument("--fd6", action="store_true", help="also time the 6-DOF fit with FD Jacobian")
    ap.add_argument("--json", help="write the figures to this file")
    args = ap.parse_args(argv)
    figures = {}

    sway_model, sway_u = sway_case()
    figures["sway_fit"] = bench_fit("sway ", sway_model, sway_u, repeat=20, with_fd=True)
    six_model, six_u = six_dof_case()
    figures["six_dof_fit"] = bench_fit("6-DOF", six_model, six_u, repeat=1, with_fd=args.fd6)

    exp = Experiment.from_model(sway_model, sway_u, DT)
    # Baseline: one process, already warm (compile excluded), per run.
    with ThreadPoolExecutor(1) as one:
        t_serial, _ = timed(
            lambda: monte_carlo(
                exp, MonteCarloConfig(args.serial_runs, seed=1), executor=one, progress=False
            )
        )
    per_run = t_serial / args.serial_runs
    t_mc, res = timed(
        lambda: monte_carlo(
            exp,
            MonteCarloConfig(args.runs, seed=2017),
            workers=args.workers,
            progress=sys.stderr.isatty(),
        )
    )
    figures["sway_monte_carlo"] = {
        "runs": args.runs,
        "workers": args.workers,
        "wall_s (spawn, import, compile included)": t_mc,
        "serial_warm_s_per_run": per_run,
        "speedup_vs_serial_warm": per_run * args.runs / t_mc,
        "converged": res.converged,
        "std_over_crlb": {p.name: p.std_over_crlb for p in res.parameters},
    }
    print(
        f"sway Monte Carlo: {args.runs} runs on {args.workers} processes in {t_mc:.1f} s "
        f"(target < 60 s); one warm process: {1e3 * per_run:.1f} ms/run -> "
        f"{per_run * args.runs / t_mc:.2f}x"
    )
    print(format_result(res), flush=True)

    if args.sixdof_runs:
        exp6 = Experiment.from_model(six_model, six_u, DT)
        t6, res6 = timed(
            lambda: monte_carlo(
                exp6,
                MonteCarloConfig(args.sixdof_runs, seed=6),
                workers=args.workers,
                progress=sys.stderr.isatty(),
            )
        )
        inside = [
            p.name
            for p in res6.parameters
            if p.std_over_crlb is not None and abs(p.std_over_crlb - 1) <= 0.25
        ]
        outside = {p.name: p.std_over_crlb for p in res6.parameters if p.name not in inside}
        figures["six_dof_monte_carlo"] = {
            "runs": args.sixdof_runs,
            "wall_s": t6,
            "converged": res6.converged,
            "within_25_percent": len(inside),
            "outside": outside,
            "std_over_crlb": {p.name: p.std_over_crlb for p in res6.parameters},
        }
        print(
            f"\n6-DOF Monte Carlo: {args.sixdof_runs} runs in {t6:.1f} s; "
            f"{len(inside)}/30 parameters with std within +-25 % of the CRLB; outside: "
            + ", ".join(f"{k} {v:.2f}" if v is not None else f"{k} -" for k, v in outside.items())
        )
        print(format_result(res6), flush=True)

    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(figures, fh, indent=2)


if __name__ == "__main__":
    main()
