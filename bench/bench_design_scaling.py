"""Scaling of the robust design's population evaluation on a Dask ``LocalCluster``.

For each setting (prior samples k, particles P, horizon T, model) the designer runs a few
PSO iterations with its populations on a cluster of 1 and of 2 worker processes (one
thread each), after a warm-up design that compiles the kernels on the workers, and prints
the time per iteration, the 2-worker speed-up, the fitted growth (log-log slope of the time
per iteration against k, P and T) and, *as a projection* (not a measurement), the time per
iteration on 32 workers: t_1 / (32 · e), e = t_1 / (2 t_2) the parallel efficiency measured
at 2 workers, held constant. The baseline of every ratio is the 1-worker run of the same
process.

    python bench/bench_design_scaling.py [--iterations 2] [--model sway|6dof|both] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from auv_excite.design.problem import DesignProblem, design
from auv_excite.design.pso import PenaltySchedule, PSOOptions


def per_iteration(problem: DesignProblem, particles: int, iterations: int, client) -> float:
    """Wall time per PSO iteration [s] with the populations on ``client``'s workers."""
    opt = PSOOptions(particles=particles, iterations=iterations, penalty=PenaltySchedule(10.0))
    tasks = max(1, sum(client.nthreads().values()))
    warm = PSOOptions(particles=particles, iterations=0, penalty=PenaltySchedule(10.0))
    design(problem, pso=warm, rng=0, executor=client.get_executor(), tasks=tasks)  # compile
    r = design(problem, pso=opt, rng=0, executor=client.get_executor(), tasks=tasks)
    return r.wall_time / (iterations + 1)


def slope(xs, ts) -> float:
    """Fitted exponent b of t ∝ x^b (least squares in log-log)."""
    return float(np.polyfit(np.log(xs), np.log(ts), 1)[0])


def main() -> None:
    from dask.distributed import Client, LocalCluster  # the optional dask extra

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=2, help="PSO moves per timed design")
    ap.add_argument(
        "--model",
        choices=("sway", "6dof", "both"),
        default="sway",
        help="the sway settings (p = 3), the 6-DOF ones (p = 30) or both",
    )
    ap.add_argument("--json", default=None, help="write the figures to this file")
    a = ap.parse_args()
    small = dict(rescore_samples=10, check_samples=10)
    settings = []
    if a.model in ("sway", "both"):  # k, particles, horizon grow from (8, 20, 60 s)
        settings += [("sway", k, 20, 60.0) for k in (8, 16, 32, 64)]
        settings += [("sway", 8, 40, 60.0), ("sway", 8, 20, 120.0), ("sway", 8, 20, 300.0)]
    if a.model in ("6dof", "both"):  # the same from (8, 10, 60 s)
        settings += [("6dof", k, 10, 60.0) for k in (8, 16, 32)]
        settings += [("6dof", 8, 20, 60.0), ("6dof", 8, 10, 120.0)]
    rows = []
    for workers in (1, 2):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)  # fmt: skip
        with cluster, Client(cluster) as client:
            for model, k, particles, horizon in settings:
                pr = DesignProblem(model=model, samples=k, horizon=horizon, **small)
                t = per_iteration(pr, particles, a.iterations, client)
                rows.append(dict(model=model, k=k, particles=particles, horizon_s=horizon,
                                 workers=workers, per_iteration_s=t))  # fmt: skip
                print(json.dumps(rows[-1]), flush=True)
    one = {(r["model"], r["k"], r["particles"], r["horizon_s"]): r["per_iteration_s"]
           for r in rows if r["workers"] == 1}  # fmt: skip
    two = {(r["model"], r["k"], r["particles"], r["horizon_s"]): r["per_iteration_s"]
           for r in rows if r["workers"] == 2}  # fmt: skip
    table = []
    for key, t1 in one.items():
        t2 = two[key]
        e = t1 / (2 * t2)
        table.append(dict(setting=list(key), t1_s=t1, t2_s=t2, speedup_2=t1 / t2,
                          projected_32_s=t1 / (32 * e)))  # fmt: skip
    growth = {}
    for model, (k0, p0, t0) in (("sway", (8, 20, 60.0)), ("6dof", (8, 10, 60.0))):
        rows_m = [(key, t) for key, t in one.items() if key[0] == model]
        if not rows_m:
            continue
        ks = [(key[1], t) for key, t in rows_m if key[2] == p0 and key[3] == t0]
        ts = [(key[3], t) for key, t in rows_m if key[1] == k0 and key[2] == p0]
        ps = [(key[2], t) for key, t in rows_m if key[1] == k0 and key[3] == t0]
        growth[model] = {"k": slope(*zip(*ks)), "horizon": slope(*zip(*ts)),
                         "particles": slope(*zip(*ps))}  # fmt: skip
    out = {"cpu_count": os.cpu_count(), "load_average": os.getloadavg(), "rows": rows,
           "table": table, "growth_exponent_1_worker": growth}  # fmt: skip
    for row in table:
        print(json.dumps(row), flush=True)
    print("fitted t ∝ x^b, 1 worker:", json.dumps(growth), flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=2, default=float)


if __name__ == "__main__":
    main()
