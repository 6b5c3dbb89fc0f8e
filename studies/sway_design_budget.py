"""Does a bigger PSO budget let the robust sway design beat the optimal one under the prior?

    .venv/bin/python studies/sway_design_budget.py [--particles 100] [--iterations 600]
                                                   [--seeds 1,2,3] [--draws 1000]

Under the ±25 % prior the robust (Bayesian) design's expected tr(M_rel⁻¹) should be lower
than the optimal (nominal) design's; with the shipped designs (40 × 200) it is 2 % higher.
This runs, per seed, the reproduction's continuation at the given budget — minimax,
then Bayesian seeded with it, then optimal seeded with both — and scores the three designs on
one common set of prior draws with the designs' known R, printing the expected criterion,
the paired difference robust − optimal with two standard errors, the criterion at nominal
and the share of draws whose noise-free |v̇| stays within 0.05 m/s². The shipped designs are
scored on the same draws first, as the baseline. Not a timing (wall times are printed only
to size the run: ~4 min per seed at 100 × 600 on the 2-core machine).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from _sway_prior import sway_design  # a sibling module (see its docstring)

from auv_excite.design.problem import (
    DesignProblem,
    design,
    save_design_profile,
    warm_start_positions,
)
from auv_excite.design.pso import PenaltySchedule, PSOOptions
from auv_excite.models import build_model
from auv_excite.models.simulation import simulate
from auv_excite.reproduce.report import (
    DESIGN_SEED_OFFSET,
    initial_positions,
    paired_difference,
    trace_per_draw,
)
from auv_excite.signals.profiles import load_profile

KEYS = (("minimax", "minimax", ()), ("robust", "bayesian", ("minimax",)),
        ("optimal", "none", ("robust", "minimax")))  # fmt: skip


def _score(model, u, draws, sigma):
    tr = trace_per_draw(model, u, draws, sigma)
    nominal = float(trace_per_draw(model, u, model.theta_nominal[None, :], sigma)[0])
    peak = np.max(np.abs(simulate(model, u, 0.05, draws).y[..., 1]), axis=1)
    return tr, nominal, float(np.mean(peak <= 0.05))


def _report(label, scored):
    for key in ("optimal", "robust", "minimax"):
        tr, nominal, kept = scored[key]
        print(f"  {label:10s} {key:8s} E[tr] {tr.mean():.5f}  nominal {nominal:.5f}  "
              f"|vdot| <= 0.05 on {100 * kept:5.1f} %")  # fmt: skip
    d = paired_difference(scored["optimal"][0], scored["robust"][0])
    print(f"  {label:10s} robust - optimal: {100 * d.diff / d.a:+.2f} "
          f"± {200 * d.diff_se / d.a:.2f} % of the optimal's E[tr]", flush=True)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--iterations", type=int, default=600)
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--draws", type=int, default=1000)
    a = ap.parse_args()
    model = build_model("sway")
    lo, hi = model.prior_bounds()
    draws = np.random.default_rng(2017).uniform(lo, hi, (a.draws, lo.size))
    sigma = sway_design("robust")[1].tolist()
    shipped = {k: _score(model, np.asarray(sway_design(k)[0].u), draws, sigma)
               for k in ("optimal", "robust", "minimax")}  # fmt: skip
    print(f"{a.draws} common prior draws (seed 2017), R known (the designs' sigma {sigma})")
    _report("shipped", shipped)
    tmp = tempfile.mkdtemp(prefix="sway-design-budget-")
    for seed in [int(s) for s in a.seeds.split(",")]:
        opts = PSOOptions(particles=a.particles, iterations=a.iterations,
                          penalty=PenaltySchedule(scale=10.0))  # fmt: skip
        found, scored, t0 = {}, {}, time.perf_counter()
        for key, robustness, seeded_with in KEYS:
            problem = DesignProblem(robustness=robustness)
            x0 = initial_positions(
                problem, max(1, a.particles // 4), np.random.default_rng([seed, 99])
            )
            for k in seeded_with:
                x0 = np.concatenate([warm_start_positions([found[k]], problem), x0])
            x0 = x0[: a.particles]
            res = design(problem, pso=opts, rng=seed + DESIGN_SEED_OFFSET[f"sway-{key}"], x_init=x0)
            found[key] = load_profile(save_design_profile(res, Path(tmp) / f"{seed}-{key}.json"))
            scored[key] = _score(model, res.u, draws, sigma)
        _report(f"seed {seed}", scored)
        print(f"  ({a.particles} x {a.iterations}, {time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
