"""The shipped 6-DOF robust design: four fins plus X_prop as a fifth designed channel.

    .venv/bin/python studies/design_6dof_xprop.py [ITERATIONS] [OUT]

The problem is ``auv_excite.reproduce.report.design_problem("6dof-robust", FULL)`` (one definition
for the shipped profile and the reproduction): 20 levels held >= 1 s per channel,
D-optimal, Bayesian over k = 8 prior samples (64 more for the envelope), noise at each
input's own SNR 30; 30 particles, seed 1. 100 iterations give the shipped
``auv_excite/signals/designs/6dof-robust.json`` bit for bit (261 s on the 2-core machine):
its input and PSO position; the criteria recorded in it were computed before the Gram
kernel (``sensitivity.gram_function``) and differ from a fresh run's in the 13th digit.
Fins alone barely excite surge (MODEL.md §7), so the thrust is designed too, within ±50 N
of trim.
"""

import argparse
import time

from auv_excite.design.problem import design, save_design_profile
from auv_excite.design.pso import PSOOptions
from auv_excite.reproduce.report import FULL, design_problem


def main(iterations: int = 100, out: str = "6dof-robust.json") -> None:
    problem = design_problem("6dof-robust", FULL)
    t0 = time.time()
    pso = PSOOptions(particles=FULL.sixdof_particles, iterations=iterations)
    result = design(problem, pso=pso, rng=1, progress=True)
    save_design_profile(result, out)
    print(f"wrote {out} in {time.time() - t0:.1f} s")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("iterations", nargs="?", type=int, default=100, help="PSO iterations [-]")
    ap.add_argument("out", nargs="?", default="6dof-robust.json", help="profile to write")
    a = ap.parse_args()
    main(a.iterations, a.out)
