"""What the robust sway design's criterion costs in evaluations, by method.

    .venv/bin/python studies/sway_design_speed.py [--seeds 5] [--draws 1000]
        [--budgets 50,100,150,200] [--figure docs/figures/sway_design_speed.png]

The shipped robust sway design (k = 20, 40 particles × 200 iterations, seed 1) sets the
bar of ``bench/bench_design.py``'s hybrid row: a method that takes ≤ 3 s should end within
0.5 % of its expected criterion. Per seed, this designs the same problem by

- the PSO at 40 particles and each of ``--budgets`` iterations (``design(method="pso")``);
- the same 40 × 200 swarm on the compiled sway kernel (``design(method="pso-native")``,
  ``design``'s default for this problem), and an 80 × 200 swarm on it (the time it saves
  spent on a larger swarm);
- the PSO at 40 × 200, its end refined by L-BFGS-B on the exact gradient
  (``design(method="hybrid")`` with the full swarm): is the PSO's end a local optimum?
- the hybrid at ``auv-excite design --method hybrid``'s default budget (20 × 30, then up
  to 3 rounds × 40 L-BFGS-B iterations);
- a CMA-ES (Hansen's (μ/μ_w, λ)-CMA-ES with 40 candidates per generation, Deb's
  feasibility ranking, the box by clipping with a penalty or by mirroring; a reference
  implementation in this file, not part of the package) on the designer's exact objective,
  with the PSO's lazy envelope check and as many evaluations as the PSO at 100 and 200
  iterations;

and scores every design on one common set of ``--draws`` prior draws (``score_input``:
the designer's known R, A-optimal on the relative parameters), with the 1000-draw measured
envelope check. Prints a table (wall time [s], expected criterion, its change against the
shipped design and against the same seed's 40 × 200 PSO [%], envelope kept) and draws the
criterion against the wall time. Wall times depend on what else the machine runs; the
evaluation counts do not. About 9 min for 5 seeds on the 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from auv_excite.design.problem import (  # noqa: E402
    DesignProblem,
    _Objective,
    _reference_cost,
    _Setup,
    aprbs_input,
    constraint_satisfaction,
    design,
    score_input,
)
from auv_excite.design.pso import LazyViolation, PenaltySchedule, PSOOptions  # noqa: E402
from auv_excite.design.refine import RefineOptions  # noqa: E402
from auv_excite.reproduce.figures import save_figure  # noqa: E402
from auv_excite.signals.designs import robust_design  # noqa: E402
from auv_excite.signals.profiles import load_profile  # noqa: E402

PARTICLES = 40
SCORE_SEED = 20261217  # the common prior draws every design is scored on


def cma_es(fun, lb, ub, candidates: int, generations: int, rng: np.random.Generator,
           sigma0: float = 0.3, boundary: str = "clip"):  # fmt: skip
    """Minimise ``fun(X [λ, d]) -> (F [λ], V [λ])`` in the box [lb, ub] by CMA-ES
    (Hansen 2016, "The CMA Evolution Strategy: A Tutorial", default weights and rates) in
    coordinates scaled to [0, 1]. A candidate outside the box is evaluated at its nearest
    point in the box (``boundary="clip"``, as the PSO keeps its particles, with 1e3 × the
    squared distance added to its rank key, Hansen's repair-and-penalise)
    or at its mirror image inside (``"mirror"``, period 2 in each coordinate); the update
    uses the samples as drawn, and candidates are ranked by Deb's rules (feasible by F,
    then by V). Returns the best feasible point evaluated, its F and the number of
    evaluations."""
    n, span = lb.size, ub - lb
    mu = candidates // 2
    w = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    w /= w.sum()
    mueff = 1.0 / np.sum(w**2)
    cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
    cs = (mueff + 2) / (n + mueff + 5)
    c1 = 2 / ((n + 1.3) ** 2 + mueff)
    cmu = min(1 - c1, 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff))
    damps = 1 + 2 * max(0.0, np.sqrt((mueff - 1) / (n + 1)) - 1) + cs
    chi_n = np.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
    m, sigma = rng.random(n), sigma0
    C, B, D = np.eye(n), np.eye(n), np.ones(n)
    pc, ps = np.zeros(n), np.zeros(n)
    best_f, best_x = np.inf, None
    for g in range(generations):
        y = rng.standard_normal((candidates, n)) @ (B * D).T
        xs = m + sigma * y
        if boundary == "clip":
            xc = np.clip(xs, 0.0, 1.0)
        else:
            xc = np.mod(xs, 2.0)
            xc = np.where(xc > 1.0, 2.0 - xc, xc)  # the mirror image in [0, 1]
        F, V = fun(lb + xc * span)
        outside = 1e3 * np.sum((xs - xc) ** 2, axis=1) if boundary == "clip" else 0.0
        # feasible by F, then infeasible by V (1e6 above any F), each + the box penalty
        order = np.argsort(np.where(V > 0, 1e6 + V, F) + outside, kind="stable")
        ok = np.flatnonzero(V <= 0)  # the best evaluated point, penalty or not
        if ok.size and F[ok].min() < best_f:
            i = ok[np.argmin(F[ok])]
            best_f, best_x = float(F[i]), lb + xc[i] * span
        ysel = y[order[:mu]]
        yw = w @ ysel
        m = m + sigma * yw
        ps = (1 - cs) * ps + np.sqrt(cs * (2 - cs) * mueff) * (B @ ((B.T @ yw) / D))
        norm = np.linalg.norm(ps) / np.sqrt(1 - (1 - cs) ** (2 * (g + 1)))
        hsig = float(norm / chi_n < 1.4 + 2 / (n + 1))
        pc = (1 - cc) * pc + hsig * np.sqrt(cc * (2 - cc) * mueff) * yw
        C = ((1 - c1 - cmu) * C + c1 * (np.outer(pc, pc) + (1 - hsig) * cc * (2 - cc) * C)
             + cmu * (ysel.T * w) @ ysel)  # fmt: skip
        sigma *= np.exp((cs / damps) * (np.linalg.norm(ps) / chi_n - 1))
        C = np.triu(C) + np.triu(C, 1).T
        d2, B = np.linalg.eigh(C)
        D = np.sqrt(np.maximum(d2, 1e-20))
    if best_x is None:
        raise RuntimeError(f"CMA-ES found no feasible point in {generations} generations")
    return best_x, best_f, candidates * generations


def cma_design(problem: DesignProblem, generations: int, seed: int, boundary: str):
    """The CMA-ES on ``design``'s objective (same reference cost, samples and violation)."""
    setup = _Setup(problem, 2)
    objective = _Objective(setup, seed, _reference_cost(setup))

    def fun(X):
        # the PSO's lazy check: a positive lower bound already proves a point infeasible
        # (it is ranked by the bound); the others' envelope draws are simulated
        F, lazy = objective(X, 0)
        if not isinstance(lazy, LazyViolation):
            return np.asarray(F), np.asarray(lazy)
        V = np.array(lazy.lower, dtype=float)
        ask = V <= 0
        if ask.any():
            V[ask] = lazy.complete(ask)
        return np.asarray(F), V

    fun(np.tile(setup.lb, (PARTICLES, 1)))  # compile outside the timing, as design's warm-up
    t0 = time.perf_counter()
    x, _, nfev = cma_es(fun, setup.lb, setup.ub, PARTICLES, generations,
                        np.random.default_rng([seed, 7]), boundary=boundary)  # fmt: skip
    wall = time.perf_counter() - t0
    u = aprbs_input(problem, x, setup.u0)
    sat = constraint_satisfaction(setup, u, problem.check_samples, np.random.default_rng([seed, 3]))
    return u, wall, nfev, sat


def run(a) -> tuple[float, list[dict]]:
    """The shipped design's expected criterion and one row per (seed, method)."""
    budgets = [int(b) for b in a.budgets.split(",")]
    problem = DesignProblem(model="sway", samples=20)
    shipped_u = load_profile(robust_design("sway")).u
    shipped = score_input(problem, shipped_u, draws=a.draws, rng=SCORE_SEED, workers=2)[0]
    print(f"shipped design (sway-robust.json, 40 x 200 PSO, seed 1): expected {shipped:.6f} "
          f"on {a.draws} draws")  # fmt: skip
    for method in ("pso", "pso-native"):  # compile (or load) each kernel
        design(problem, pso=PSOOptions(particles=PARTICLES, iterations=1), rng=0, method=method)
    rows = []

    def add(seed, method, u, wall, nfev, sat):
        expected = score_input(problem, u, draws=a.draws, rng=SCORE_SEED, workers=2)[0]
        rows.append(dict(seed=seed, method=method, wall_s=wall, nfev=int(nfev),
                         expected=expected, envelope=sat))  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)

    for seed in range(a.seeds):
        for it in budgets:
            opt = PSOOptions(particles=PARTICLES, iterations=it, penalty=PenaltySchedule(10.0))
            r = design(problem, pso=opt, rng=seed, method="pso")
            add(seed, f"pso 40x{it}", r.u, r.wall_time, r.pso.nfev, r.constraint_satisfaction)
        opt = PSOOptions(particles=PARTICLES, iterations=200, penalty=PenaltySchedule(10.0))
        r = design(problem, pso=opt, rng=seed, method="pso-native")
        add(seed, "pso-native 40x200", r.u, r.wall_time, r.pso.nfev, r.constraint_satisfaction)
        opt = PSOOptions(particles=2 * PARTICLES, iterations=200, penalty=PenaltySchedule(10.0))
        r = design(problem, pso=opt, rng=seed, method="pso-native")
        add(seed, "pso-native 80x200", r.u, r.wall_time, r.pso.nfev, r.constraint_satisfaction)
        opt = PSOOptions(particles=PARTICLES, iterations=200, penalty=PenaltySchedule(10.0))
        r = design(problem, pso=opt, rng=seed, method="hybrid", refine=RefineOptions())
        add(seed, "pso 40x200 + L-BFGS-B", r.u, r.wall_time, r.pso.nfev,
            r.constraint_satisfaction)  # fmt: skip
        opt = PSOOptions(particles=20, iterations=30, penalty=PenaltySchedule(10.0))
        r = design(problem, pso=opt, rng=seed, method="hybrid", refine=RefineOptions())
        add(seed, "hybrid 20x30 + L-BFGS-B", r.u, r.wall_time, r.pso.nfev,
            r.constraint_satisfaction)  # fmt: skip
        for boundary in ("clip", "mirror"):
            for gens in (100, 200):
                u, wall, nfev, sat = cma_design(problem, gens, seed, boundary)
                add(seed, f"cma-es {boundary} 40x{gens}", u, wall, nfev, sat)
    return shipped, rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0 … n−1 (5)")
    ap.add_argument("--draws", type=int, default=1000, help="common prior draws (1000)")
    ap.add_argument("--budgets", default="50,100,150,200", help="PSO iterations at 40 particles")
    ap.add_argument("--figure", default="docs/figures/sway_design_speed.png")
    ap.add_argument("--json", default=None, help="write the rows to this file")
    ap.add_argument("--replot", default=None, help="table and figure from this --json file")
    a = ap.parse_args()
    if a.replot:
        with open(a.replot) as fh:
            saved = json.load(fh)
        shipped, rows = saved["shipped_expected"], saved["rows"]
    else:
        shipped, rows = run(a)
    if a.json and not a.replot:
        with open(a.json, "w") as fh:
            json.dump({"shipped_expected": shipped, "rows": rows}, fh, indent=2)

    pso200 = {r["seed"]: r["expected"] for r in rows if r["method"] == "pso 40x200"}
    methods = list(dict.fromkeys(r["method"] for r in rows))
    print(f"\n{'method':26s} {'wall [s]':>14s} {'nfev':>6s} {'vs shipped [%]':>18s} "
          f"{'vs own 40x200 [%]':>18s} {'envelope':>9s}")  # fmt: skip
    summary = []
    for m in methods:
        rs = [r for r in rows if r["method"] == m]
        wall = [r["wall_s"] for r in rs]
        vs_ship = [100 * (r["expected"] - shipped) / shipped for r in rs]
        vs_own = [100 * (r["expected"] - pso200[r["seed"]]) / pso200[r["seed"]] for r in rs]
        env = min(r["envelope"] for r in rs)
        summary.append(dict(method=m, wall=wall, vs_shipped=vs_ship, vs_own=vs_own, envelope=env))
        print(f"{m:26s} {min(wall):6.2f}–{max(wall):6.2f} {rs[0]['nfev']:6d} "
              f"{min(vs_ship):+8.2f}…{max(vs_ship):+7.2f} {min(vs_own):+8.2f}…{max(vs_own):+7.2f} "
              f"{env:9.3f}")  # fmt: skip

    seeds = len({r["seed"] for r in rows})
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for m in summary:
        ax.scatter(m["wall"], m["vs_shipped"], label=m["method"], s=22)
    top = max(max(m["vs_shipped"]) for m in summary)
    ax.fill_between([0, 3.0], -2, 0.5, color="tab:green", alpha=0.15,
                    label="target: ≤ 3 s, ≤ +0.5 %")  # fmt: skip
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_yscale("symlog", linthresh=5.0)
    ax.set_xlim(0, None)
    ax.set_ylim(-2, top * 6)
    ax.set_xlabel("design wall time [s] (2-core machine)")
    ax.set_ylabel("expected criterion vs shipped design [%] (symlog)")
    ax.set_title(f"robust sway design, k = 20: {seeds} seeds, common prior draws")
    ax.legend(fontsize=7, loc="upper center", ncol=3)
    save_figure(fig, a.figure)
    print(f"figure: {a.figure}")


if __name__ == "__main__":
    main()
