"""What designing for the nuisances changes for the shipped sway design.

The shipped robust sway design (``auv_excite/signals/designs/sway-robust.json``) was made
for a fit that knows the start and the sensors' offsets. A real trial's fit estimates them
too (``--bias v,vdot --initial v``), and its derivatives' CRLB is then the Schur complement
of the joint information. This study re-runs the shipped design's problem, swarm and seed
with those nuisances marginalised in the criterion (``auv-excite design --bias v,vdot
--initial v``), then sets the two inputs side by side:

- the design criterion (expected over 1000 prior draws, A-optimal on the relative
  parameters, the designer's known σ) with the nuisances known and marginalised;
- the relative CRLB [%] of each derivative at θN, SNR 30, nuisances estimated;
- per input and per start (at rest, as the design assumes, and at v = 0.15 m/s, the
  campaign of ``studies/sway_nuisances.py``), the relative CRLB [%] at θN, SNR 30, and a
  Monte Carlo campaign over the ±25 % prior (``uncertainty`` 0.25) with a −2 mm/s DVL and a
  4 mm/s² IMU offset, offsets and start estimated: std of the relative error per
  derivative, std/CRLB and coverage.

Writes the new profile (``--profile``), the figure (``--figure``) and prints the tables.

    python studies/sway_nuisance_design.py --runs 500 --seed 3
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from auv_excite.design.information import analyse  # noqa: E402
from auv_excite.design.problem import (  # noqa: E402
    DesignProblem,
    design,
    save_design_profile,
    score_input,
)
from auv_excite.design.pso import PenaltySchedule, PSOOptions  # noqa: E402
from auv_excite.identification.evaluation import MonteCarloConfig, monte_carlo  # noqa: E402
from auv_excite.models.nuisances import Nuisances  # noqa: E402
from auv_excite.reproduce.figures import save_figure  # noqa: E402
from auv_excite.signals.designs import robust_design  # noqa: E402
from auv_excite.signals.profiles import load_profile  # noqa: E402

OFFSETS = {"v": -0.002, "vdot": 0.004}  # DVL [m/s], IMU [m/s²]
SEAS = {
    "start at rest": {"sensor_bias": OFFSETS, "initial_state": {"v": 0.0}},
    "start at v = 0.15 m/s": {"sensor_bias": OFFSETS, "initial_state": {"v": 0.15}},
}
BIASES, STATES = ("v", "vdot"), ("v",)
NUISANCES = Nuisances(bias=dict.fromkeys(BIASES, "estimate"),
                      initial=dict.fromkeys(STATES, "estimate"))  # fmt: skip


def shipped_problem() -> tuple[DesignProblem, PSOOptions, int]:
    """The shipped sway design's problem, swarm and seed, from its own design block."""
    block = json.loads(Path(robust_design("sway")).read_text())["design"]
    pr, pso = block["problem"], block["pso"]
    base = DesignProblem(model=pr["model"], samples=pr["samples"], sampling=pr["sampling"],
                         robustness=pr["robustness"], criterion=pr["criterion"])  # fmt: skip
    if base.to_dict() != pr:  # the rest of the shipped problem is at the defaults
        raise SystemExit(f"the shipped problem is not the default one: {pr}")
    options = PSOOptions(particles=pso["particles"], iterations=pso["iterations"],
                         penalty=PenaltySchedule(scale=pso["penalty"]["scale"]))  # fmt: skip
    return base, options, int(block["seed"])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=500, help="Monte Carlo runs per input")
    parser.add_argument("--seed", type=int, default=3, help="Monte Carlo base seed")
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument("--profile", default="logs/sway-robust-nuisances.json",
                        help="where the nuisance-aware design is written")  # fmt: skip
    parser.add_argument("--figure", default="docs/figures/fig_sway_nuisance_design.png")
    args = parser.parse_args(argv)

    base, pso, seed = shipped_problem()
    aware = dataclasses.replace(base, nuisance_biases=BIASES, nuisance_states=STATES)
    result = design(aware, pso=pso, rng=seed, progress=True)
    out = save_design_profile(result, args.profile)
    print(f"wrote {out} ({result.wall_time:.1f} s, constraints kept in "
          f"{100 * result.constraint_satisfaction:.1f} % of the prior)")  # fmt: skip

    inputs = {"shipped": load_profile(robust_design("sway")), "nuisance-aware": load_profile(out)}
    problems = {"known": base, "marginalised": aware}
    print("\nexpected design criterion over 1000 prior draws (smaller is better):")
    for label, prof in inputs.items():
        vals = {k: score_input(pr, prof.u, 1000, [seed, 2], workers=2)[0]
                for k, pr in problems.items()}  # fmt: skip
        print(f"  {label:<15} nuisances known {vals['known']:.5g}   "
              f"marginalised {vals['marginalised']:.5g}")  # fmt: skip

    model = inputs["shipped"].build_model()
    names = list(model.parameter_names)
    band = 3 * np.sqrt(0.95 * 0.05 / args.runs) * 100
    fig, axes = plt.subplots(1, 1 + len(SEAS), figsize=(14, 3.8))
    for label, prof in inputs.items():
        t = prof.sample_period * np.arange(prof.u.shape[0])
        axes[0].step(t, np.rad2deg(prof.u[:, 0]), where="post", label=label, lw=1)
    axes[0].set(xlabel="t [s]", ylabel="δr [deg]", title="inputs")
    axes[0].legend(fontsize=8)
    x = np.arange(len(names))
    for ax, (sea_label, sea) in zip(axes[1:], SEAS.items(), strict=True):
        x0 = model.x0.copy()
        x0[list(model.state_names).index("v")] = sea["initial_state"]["v"]
        print(f"\n== {sea_label}: relative CRLB [%] at θN, SNR 30, offsets and start estimated")
        for k, (label, prof) in enumerate(inputs.items()):
            r = analyse(model, prof.u, prof.sample_period, nuisances=NUISANCES, x0=x0)
            print(f"  {label:<15} " + "  ".join(
                f"{n} {v:6.3f}" for n, v in zip(names, r.relative_crlb_percent)))  # fmt: skip
            config = MonteCarloConfig(runs=args.runs, seed=args.seed, uncertainty=0.25,
                                      nuisances=NUISANCES, **sea)  # fmt: skip
            path = robust_design("sway") if label == "shipped" else out
            res = monte_carlo(str(path), config, workers=args.workers, progress=True)
            print(f"  {label}: {res.converged} of {res.runs} converged, prior ±25 %")
            print(f"    {'param':<6} {'std err [% of θN]':>18} {'std/CRLB':>9} {'cover95 %':>10}")
            rel = [100 * p.error_std / abs(p.nominal) for p in res.parameters]
            for p, v in zip(res.parameters, rel, strict=True):
                print(f"    {p.name:<6} {v:18.3f} {p.std_over_crlb:9.3f} "
                      f"{100 * p.coverage_95:10.1f}")  # fmt: skip
            ax.bar(x + 0.38 * (k - 0.5), rel, 0.38, label=f"{label}: Monte Carlo std")
            ax.plot(x + 0.38 * (k - 0.5), r.relative_crlb_percent, "k_", ms=14)
        ax.set(xticks=x, xticklabels=names, yscale="log", ylabel="std of error [% of θN]",
               title=f"{sea_label} (— CRLB at θN)")  # fmt: skip
        ax.legend(fontsize=7)
    print(f"\ncoverage band (3 binomial SE): 95 ± {band:.1f} %")
    fig.suptitle(f"sway: design for the nuisance fit (offsets and start estimated), "
                 f"{args.runs} runs over the ±25 % prior")  # fmt: skip
    save_figure(fig, Path(args.figure))  # whole or not at all, 110 dpi
    print(f"wrote {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
