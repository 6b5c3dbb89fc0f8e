"""A sway Monte Carlo on a Dask ``LocalCluster`` of 1 and of 2 worker processes.

Prints, in one run: the wall time of the same seeded campaign on one worker and on two
(one thread each, warmed up by a short campaign first so that neither pays the JAX
compile), the speed-up (target: 2 workers on 2 cores >= 1.7 x one worker), and whether the
two give the same records bit for bit.

    python bench/bench_dask_montecarlo.py [--runs 1000] [--seed 4]
"""

from __future__ import annotations

import argparse
import json
import time

from dask.distributed import Client, LocalCluster

from auv_excite.identification.evaluation import Experiment, MonteCarloConfig, monte_carlo
from auv_excite.signals.designs import robust_design
from auv_excite.signals.profiles import load_profile


def campaign(experiment, runs: int, seed: int, workers: int) -> tuple[float, str]:
    """Wall time [s] of the campaign on a fresh cluster of ``workers`` processes, and its
    records as JSON."""
    with (
        LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                     host="127.0.0.1", dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):  # fmt: skip
        ex = client.get_executor()
        monte_carlo(experiment, MonteCarloConfig(runs=2 * workers, seed=seed + 1),
                    executor=ex, chunk_size=1, progress=False)  # fmt: skip
        t0 = time.perf_counter()
        res = monte_carlo(experiment, MonteCarloConfig(runs=runs, seed=seed), executor=ex,
                          progress=False)  # fmt: skip
        wall = time.perf_counter() - t0
    return wall, json.dumps(res.to_dict(include_runs=True))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000, help="runs per campaign (1000)")
    ap.add_argument("--seed", type=int, default=4, help="campaign seed (4)")
    args = ap.parse_args()
    experiment = Experiment.from_profile(load_profile(robust_design("sway")))
    one, a = campaign(experiment, args.runs, args.seed, 1)
    two, b = campaign(experiment, args.runs, args.seed, 2)
    print(f"sway Monte Carlo, {args.runs} runs on a LocalCluster (processes, 1 thread each)")
    print(f"  1 worker : {one:7.2f} s")
    print(f"  2 workers: {two:7.2f} s")
    print(f"  speed-up : {one / two:.2f} x (target >= 1.7 on 2 cores)")
    print(f"  same records bit for bit: {a == b}")


if __name__ == "__main__":
    main()
