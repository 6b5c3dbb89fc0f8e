"""Benchmarks of the robust input design.

Prints, in one run, with a baseline measured in the same run:

- one population evaluation (P × k sensitivity trajectories) through the design's fused
  kernel, and the same population through the core paths
  (``output_sensitivities`` → ``fisher_information`` → ``criterion``, and
  ``output_gram`` → ``criterion``), as ratios;
- the same sway population through the compiled kernel of ``method="pso-native"``
  (:mod:`auv_excite.models.native`), as a ratio;
- the sway robust design (k = 20, 40 particles, 200 iterations) by ``method="pso"`` (the
  JAX kernels) and by ``method="pso-native"`` (the same swarm on the compiled kernel;
  ``design``'s default for sway), each after a 2-iteration warm-up that compiles its
  kernels: wall time of the PSO and of the whole call (setup, re-scoring on 1000 draws and
  the 1000-draw measured constraint check included), both expected criteria, whether the
  two ended at the same position, and the ratios; ``--seeds`` repeats it per seed;
- with ``--sixdof``: the 6-DOF robust design (k = 8, 30 particles, 100 iterations);
  ``--sixdof-iterations`` runs fewer iterations and also prints the per-iteration cost;
  ``--envelope-baseline`` runs it twice after a 1-iteration warm-up that compiles its
  kernels, first with the envelope check in one pass (no partial check first, as
  ``_PARTIAL_MIN_SAMPLES`` above 64 makes it), then as ``design`` runs it, and prints the
  ratio, the envelope rows of the swarm each simulated (the 64 reference-input rows that
  choose the partial check's samples apart) and the wall time spent simulating them, and
  whether both ended at the same position;
- with ``--method hybrid``: the same designs by ``method="hybrid"`` (a short swarm, then
  exact-gradient refinement; the swarm budgets of ``auv-excite design``'s hybrid
  defaults) beside the PSO's, with both times, both expected criteria and the ratios.
  ``--problem shipped`` designs the shipped 6-DOF problem instead (four fins and X_prop,
  D-optimal, 20 levels per channel: ``reproduce.report.design_problem("6dof-robust")``,
  seed 1, as the shipped profile), and ``--no-baseline`` skips the PSO run of the 6-DOF
  case and compares with the shipped profile's recorded figures.

Targets: sway < 10 s, 6-DOF < 5 min on the 2-core CI machine (PSO); the sway design ≤ 3 s
within 0.5 % of the PSO's criterion (pso-native, hybrid), 6-DOF ≤ 60 s no worse than the
PSO's (hybrid). The figures depend on what else the machine runs; the ratios do not.

    python bench/bench_design.py [--seeds 0 1 2] [--sixdof] [--envelope-baseline]
        [--method hybrid] [--problem shipped] [--no-baseline] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from auv_excite.cli.design import SWARM
from auv_excite.design.information import criterion, fisher_information
from auv_excite.design.problem import (
    DesignProblem,
    _reference_cost,
    _Setup,
    aprbs_input,
    design,
    native_kernel_refusal,
)
from auv_excite.design.pso import PenaltySchedule, PSOOptions
from auv_excite.design.refine import RefineOptions
from auv_excite.models.noise import NoiseModel
from auv_excite.models.sensitivity import output_sensitivities
from auv_excite.reproduce.options import FULL
from auv_excite.reproduce.report import design_problem
from auv_excite.signals.designs import robust_design
from auv_excite.signals.profiles import load_profile


def population_ratio(problem: DesignProblem, particles: int) -> dict:
    """Fused kernel vs core path on one population (compilation excluded)."""
    s = _Setup(problem, min(4, os.cpu_count() or 1))
    _reference_cost(s)
    rng = np.random.default_rng(0)
    th = np.tile(s.draw(problem.samples, "lhs", rng), (particles, 1))
    x = s.lb + rng.random((particles, s.lb.size)) * (s.ub - s.lb)
    u = np.repeat(aprbs_input(problem, x, s.u0), problem.samples, axis=0)

    def fused():
        G, ss, _ = s.ev.sens(th, u)
        return s.criteria(G, ss, th)

    def noise_sigma(y):  # the design's R: known (reference input) or each run's own RMS
        if s.sigma_known is not None:
            return np.broadcast_to(s.sigma_known, y.shape[:-2] + y.shape[-1:])
        return NoiseModel(snr=problem.snr).sigma(y)

    def core():
        y, S = output_sensitivities(s.model, u, problem.sample_period, th)
        M = fisher_information(S, noise_sigma(y))
        return criterion(M, th, kind=problem.criterion)

    def gram():
        from auv_excite.models.sensitivity import output_gram

        y, G = output_gram(s.model, u, problem.sample_period, th)
        M = np.einsum("bc,bcpq->bpq", 1.0 / noise_sigma(y) ** 2, G)
        return criterion(M, th, kind=problem.criterion)

    fns = [("fused", fused), ("core", core), ("gram", gram)]
    if native_kernel_refusal(problem) is None:
        nat = _Setup(problem, min(4, os.cpu_count() or 1), kernel="native")

        def native():
            G, ss, _ = nat.ev.sens(th, u)
            return nat.criteria(G, ss, th)

        fns.append(("native", native))
    out = {}
    for name, fn in fns:
        fn()  # compile
        t0 = time.perf_counter()
        val = fn()
        out[name] = time.perf_counter() - t0
        out[name + "_value"] = val
    agree = float(np.max(np.abs(out["fused_value"] - out["core_value"]) / out["core_value"]))
    res = {
        "batch": int(th.shape[0]),
        "fused_s": out["fused"],
        "core_s": out["core"],
        "speedup": out["core"] / out["fused"],
        "core_output_gram_s": out["gram"],
        "speedup_vs_output_gram": out["gram"] / out["fused"],
        "max_rel_difference": agree,
    }
    if "native" in out:
        res["native_s"] = out["native"]
        res["native_speedup_vs_fused"] = out["fused"] / out["native"]
        res["native_max_rel_difference"] = float(
            np.max(np.abs(out["native_value"] - out["fused_value"]) / out["fused_value"])
        )
    return res


def run_design(
    problem: DesignProblem,
    particles: int,
    iterations: int,
    method: str = "pso",
    seed: int = 0,
    scale: float = 10.0,
    refine: RefineOptions | None = None,
) -> dict:
    opt = PSOOptions(
        particles=particles, iterations=iterations, penalty=PenaltySchedule(scale=scale)
    )
    t0 = time.perf_counter()
    r = design(problem, pso=opt, rng=seed, method=method, refine=refine)
    total = time.perf_counter() - t0
    return {
        "method": method,
        "seed": seed,
        "x": r.x,
        "particles": particles,
        "iterations": iterations,
        "pso_wall_s": r.wall_time,
        "total_s": total,
        "per_iteration_s": r.wall_time / (iterations + 1),
        "criterion_expected": r.criterion_expected,
        "criterion_nominal": r.criterion_nominal,
        "constraint_satisfaction": r.constraint_satisfaction,
        "success": r.pso.success,
        "criterion_normalised": r.pso.criterion,
    }


def _plain(value):
    """JSON form of a figure the encoder does not know: arrays as lists, numbers as
    floats."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    return float(value)


def envelope_rows(problem: DesignProblem, particles: int, iterations: int, staged: bool):
    """run_design with the partial envelope check on or off, and the envelope rows it
    simulated (the constraint samples' trajectories, the criterion samples' apart)."""
    import auv_excite.design.problem as problem_module

    rows, spent, real = [], [0.0], problem_module._Setup.sim_rows
    limit = problem_module._PARTIAL_MIN_SAMPLES

    def counted(self, theta, *args, **kwargs):
        rows.append(len(theta))
        t0 = time.perf_counter()
        try:
            return real(self, theta, *args, **kwargs)
        finally:
            spent[0] += time.perf_counter() - t0

    problem_module._Setup.sim_rows = counted
    problem_module._PARTIAL_MIN_SAMPLES = limit if staged else 10**9
    try:
        out = run_design(problem, particles, iterations)
    finally:
        problem_module._Setup.sim_rows = real
        problem_module._PARTIAL_MIN_SAMPLES = limit
    out["method"] = "pso, partial envelope check" if staged else "pso, envelope in one pass"
    out["envelope_rows"] = sum(rows)
    out["envelope_s"] = spent[0]  # wall time in the swarm's envelope simulations
    return out


def compare(name: str, pso: dict, other: dict) -> dict:
    """Both methods' figures and the ratios (time PSO / other; criterion change [%] of
    the other method against the PSO, relative to |PSO|, negative = better)."""
    change = (
        100.0
        * (other["criterion_expected"] - pso["criterion_expected"])
        / abs(pso["criterion_expected"])
    )
    out = {
        "pso": {k: v for k, v in pso.items() if k != "x"},
        other["method"]: {k: v for k, v in other.items() if k != "x"},
        "speedup_total": pso["total_s"] / other["total_s"],
        "speedup_optimisation": pso["pso_wall_s"] / other["pso_wall_s"],
        "time_ratio_total": other["total_s"] / pso["total_s"],
        "criterion_change_percent": change,
    }
    if "x" in pso and "x" in other:
        out["same_position"] = bool(np.array_equal(pso["x"], other["x"]))
    print(f"{name}: {json.dumps(out, default=_plain)}", flush=True)
    return out


def sway_native(sway: DesignProblem, seeds) -> list[dict]:
    """The sway design by the PSO and by pso-native, seed by seed, kernels compiled first."""
    for method in ("pso", "pso-native"):
        run_design(sway, 40, 2, method=method)  # compiles (or loads) the method's kernels
    rows = []
    for seed in seeds:
        base = run_design(sway, 40, 200, seed=seed)
        new = run_design(sway, 40, 200, method="pso-native", seed=seed)
        rows.append(compare(f"sway pso-native vs PSO, seed {seed}", base, new))
    return rows


def shipped_baseline() -> dict:
    """The shipped 6-DOF profile's recorded figures (30 × 100 PSO, seed 1)."""
    b = load_profile(robust_design("6dof")).design
    return {
        "method": "pso (shipped profile)",
        "pso_wall_s": b["wall_time_s"],
        "total_s": b["wall_time_s"],
        "criterion_expected": b["criterion"]["expected"],
        "constraint_satisfaction": b["constraint_satisfaction"]["fraction"],
        "criterion_normalised": b["pso_result"]["criterion_normalised"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sixdof", action="store_true", help="also run the 6-DOF design")
    ap.add_argument("--sixdof-iterations", type=int, default=100)
    ap.add_argument("--envelope-baseline", action="store_true",
                    help="6-DOF: also check the envelope in one pass, a baseline")  # fmt: skip
    ap.add_argument("--method", choices=("pso", "hybrid"), default="pso",
                    help="hybrid: also run the hybrid method and print the ratios")  # fmt: skip
    ap.add_argument("--problem", choices=("bench", "shipped"), default="bench",
                    help="6-DOF problem: the bench's (4 fins, trace) or the shipped")  # fmt: skip
    ap.add_argument("--no-baseline", action="store_true",
                    help="6-DOF hybrid: compare with the shipped profile, no PSO run")  # fmt: skip
    ap.add_argument("--refine-iterations", type=int, default=RefineOptions().iterations,
                    help="hybrid: L-BFGS-B iterations per round")  # fmt: skip
    ap.add_argument("--refine-rounds", type=int, default=RefineOptions().rounds,
                    help="hybrid: penalty rounds")  # fmt: skip
    ap.add_argument("--seeds", type=int, nargs="+", default=[0],
                    help="sway: seeds of the PSO / pso-native comparison")  # fmt: skip
    ap.add_argument("--json", default=None, help="write the figures to this file")
    a = ap.parse_args()
    if a.envelope_baseline and (not a.sixdof or a.problem != "bench"):
        ap.error("--envelope-baseline compares the bench's 6-DOF design: give --sixdof, "
                 "without --problem shipped")  # fmt: skip
    refine = RefineOptions(iterations=a.refine_iterations, rounds=a.refine_rounds)
    from auv_excite.core.jaxtools import jax

    out = {
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg(),
        "backend": f"{jax.default_backend()} ({jax.devices()[0].device_kind})",
    }
    print(f"JAX backend {out['backend']}, {out['cpu_count']} CPUs", flush=True)
    sway = DesignProblem(model="sway", samples=20)
    out["sway_population"] = population_ratio(sway, 40)
    print("sway population (40 x 20):", json.dumps(out["sway_population"]), flush=True)
    out["sway_native"] = sway_native(sway, a.seeds)
    out["sway_design"] = out["sway_native"][0]["pso"]  # the PSO at the first seed
    if a.method == "hybrid":
        hyb = run_design(sway, *SWARM["sway", "hybrid"], method="hybrid", refine=refine)
        out["sway_hybrid"] = compare("sway hybrid vs PSO", out["sway_design"], hyb)
    if a.sixdof and a.problem == "shipped":
        six = design_problem("6dof-robust", FULL)
        base = (
            shipped_baseline()
            if a.no_baseline
            else run_design(six, 30, a.sixdof_iterations, seed=1, scale=1.0)
        )
        hyb = run_design(six, *SWARM["6dof", "hybrid"], method="hybrid", seed=1, scale=1.0,
                         refine=refine)  # fmt: skip
        out["sixdof_hybrid"] = compare("6-DOF (shipped problem) hybrid vs PSO", base, hyb)
    elif a.sixdof:
        six = DesignProblem(model="6dof", samples=8, constraint_samples=64)
        out["sixdof_population"] = population_ratio(six, 30)
        print("6-DOF population (30 x 8):", json.dumps(out["sixdof_population"]), flush=True)
        if a.envelope_baseline:
            run_design(six, 30, 1)  # compiles the envelope and check kernels for both
            one = envelope_rows(six, 30, a.sixdof_iterations, staged=False)
            out["sixdof_design"] = envelope_rows(six, 30, a.sixdof_iterations, staged=True)
            cmp = compare("6-DOF envelope check, partial vs one pass", one, out["sixdof_design"])
            rows = (out["sixdof_design"]["envelope_rows"], one["envelope_rows"])
            spent = (out["sixdof_design"]["envelope_s"], one["envelope_s"])
            cmp["envelope_rows_ratio"] = rows[0] / rows[1]
            print(f"  envelope rows {rows[0]} against {rows[1]} ({rows[0] / rows[1]:.2f}); "
                  f"their simulation {spent[0]:.1f} s against {spent[1]:.1f} s "
                  f"({spent[0] / spent[1]:.2f})", flush=True)  # fmt: skip
            out["sixdof_envelope"] = cmp
        else:
            out["sixdof_design"] = run_design(six, 30, a.sixdof_iterations)
        print(
            f"6-DOF robust design k=8, 30 particles, {a.sixdof_iterations} it:",
            json.dumps({k: v for k, v in out["sixdof_design"].items() if k != "x"}),
            flush=True,
        )
        if a.method == "hybrid":
            hyb = run_design(six, *SWARM["6dof", "hybrid"], method="hybrid", refine=refine)
            out["sixdof_hybrid"] = compare("6-DOF hybrid vs PSO", out["sixdof_design"], hyb)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=2, default=_plain)


if __name__ == "__main__":
    main()
