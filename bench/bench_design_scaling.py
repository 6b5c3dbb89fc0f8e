"""Scaling of the robust design's population evaluation on a Dask ``LocalCluster``.

For each setting (prior samples k, particles P, horizon T, model) the designer runs a few
PSO iterations with its populations on a cluster of 1 and of 2 worker processes (one
thread each), after a warm-up design that compiles the kernels on the workers, and prints
the time per iteration, the 2-worker speed-up, the fitted growth (log-log slope of the time
per iteration against k, P and T) and, *as a projection* (not a measurement), the time per
iteration on 32 workers: t_1 / (32 · e), e = t_1 / (2 t_2) the parallel efficiency measured
at 2 workers, held constant. The baseline of every ratio is the 1-worker run of the same
process. ``--payload`` prints instead what one design iteration of the shipped problems
(sway k 20 × P 40; 6-DOF k 8 × P 30, five channels, 64 envelope draws) sends to the
workers and gets back [MB, pickled], against one input copy per row and the rows' Gram
matrices, and how many cores one 6-DOF task on one thread keeps
busy (CPU time over wall time; under ``taskset -c 0`` the same task held to one core).

    python bench/bench_design_scaling.py [--iterations 2] [--model sway|6dof|both]
        [--payload] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from auv_excite.cli.design import SWARM
from auv_excite.design.problem import DesignProblem, _Setup, aprbs_input, design
from auv_excite.design.pso import PenaltySchedule, PSOOptions
from auv_excite.reproduce.options import FULL
from auv_excite.reproduce.report import design_problem


def per_iteration(problem: DesignProblem, particles: int, iterations: int, client) -> float:
    """Wall time per PSO iteration [s] with the populations on ``client``'s workers."""
    opt = PSOOptions(particles=particles, iterations=iterations, penalty=PenaltySchedule(10.0))
    tasks = max(1, sum(client.nthreads().values()))
    warm = PSOOptions(particles=particles, iterations=0, penalty=PenaltySchedule(10.0))
    design(problem, pso=warm, rng=0, executor=client.get_executor(), tasks=tasks)  # compile
    r = design(problem, pso=opt, rng=0, executor=client.get_executor(), tasks=tasks)
    return r.wall_time / (iterations + 1)


class _Counting(ThreadPoolExecutor):
    """Runs the tasks here and adds up their pickled arguments and results [bytes], and
    what one input copy per row and the rows' ny Gram matrices would have been."""

    def __init__(self, problem: DesignProblem):
        super().__init__(1)
        self.sent = self.received = self.tasks = 0
        self.rows = self.gram = 0
        s = _Setup(problem, 1)
        self.input_bytes = problem.n_samples * len(problem.channels) * 8
        r = s.theta_nominal.size + len(problem.nuisance_biases) + len(problem.nuisance_states)
        self.gram_bytes = s.model.n_outputs * r * r * 8

    def submit(self, fn, *args, **kwargs):
        future = super().submit(fn, *args, **kwargs)
        self.sent += len(pickle.dumps((fn, args, kwargs)))
        self.received += len(pickle.dumps(future.result()))
        self.tasks += 1
        kind, rows = args[1], args[2][1].size  # theta as (samples, index)
        self.rows += rows * self.input_bytes  # one input copy per row
        if kind == "criteria":  # ny Gram matrices per row instead of F
            self.gram += rows * self.gram_bytes
        return future


def payload() -> list[dict]:
    """Bytes one PSO iteration moves, for the shipped sway and 6-DOF problems."""
    out = []
    for name in ("sway-robust", "6dof-robust"):
        pr = design_problem(name, FULL)
        particles = SWARM[pr.model, "pso"][0]
        one = PSOOptions(particles=particles, iterations=0, penalty=PenaltySchedule(10.0))
        two = PSOOptions(particles=particles, iterations=1, penalty=PenaltySchedule(10.0))
        counts = []
        for opt in (one, two):
            with _Counting(pr) as pool:
                design(pr, pso=opt, rng=1, executor=pool, tasks=2)
            counts.append((pool.sent, pool.received, pool.rows, pool.gram, pool.tasks))
        d = [b - a for a, b in zip(*counts, strict=True)]  # the second evaluation alone
        out.append(dict(problem=name, k=pr.samples, particles=particles, tasks=d[4],
                        sent_mb=d[0] / 1e6, received_mb=d[1] / 1e6,
                        inputs_one_per_row_mb=d[2] / 1e6, gram_matrices_mb=d[3] / 1e6))  # fmt: skip
        print(json.dumps(out[-1]), flush=True)
    return out


def task_cores(rows: int = 40, calls: int = 5) -> dict:
    """CPU time over wall time of one worker's task: ``rows`` 6-DOF criterion rows on one
    thread, ``calls`` times (after a compiling call). Run it under ``taskset -c 0`` to see
    the same task held to one core."""
    pr = DesignProblem(model="6dof", samples=8)
    s = _Setup(pr, 1)
    rng = np.random.default_rng(0)
    th = s.draw(rows, "lhs", rng)
    x = s.lb + rng.random((rows, s.lb.size)) * (s.ub - s.lb)
    u = aprbs_input(pr, x, s.u0)
    s.criteria_rows(th, u, np.arange(rows))
    c0, t0 = time.process_time(), time.perf_counter()
    for _ in range(calls):
        s.criteria_rows(th, u, np.arange(rows))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    out = dict(rows=rows, calls=calls, wall_s=wall, cpu_s=cpu, cores_busy=cpu / wall,
               affinity=len(os.sched_getaffinity(0)))  # fmt: skip
    print(json.dumps(out), flush=True)
    return out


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
    ap.add_argument("--payload", action="store_true",
                    help="print what an iteration moves, a task's cores; stop")  # fmt: skip
    ap.add_argument("--json", default=None, help="write the figures to this file")
    a = ap.parse_args()
    if a.payload:
        out = {"payload": payload(), "task_cores": task_cores()}
        if a.json:
            with open(a.json, "w") as fh:
                json.dump(out, fh, indent=2)
        return
    small = dict(rescore_samples=10, check_samples=10)
    settings = []
    if a.model in ("sway", "both"):  # k, particles, horizon grow from (8, 20, 60 s)
        settings += [("sway", k, 20, 60.0) for k in (8, 16, 32, 64)]
        settings += [("sway", 8, 40, 60.0), ("sway", 8, 20, 120.0), ("sway", 8, 20, 300.0)]
    if a.model in ("6dof", "both"):  # the same from (8, 10, 60 s)
        settings += [("6dof", k, 10, 60.0) for k in (8, 16, 32, 64)]
        settings += [("6dof", 8, 20, 60.0), ("6dof", 8, 10, 120.0), ("6dof", 8, 10, 300.0)]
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
