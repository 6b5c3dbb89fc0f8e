"""Reproduce Nouri & Valadi (2017) end to end: ``auv-excite reproduce``.

One command runs the paper's sway and 6-DOF studies and writes, into ``--out``:

- ``report.md`` — every table beside the paper's numbers (MODEL.md §9) with a verdict per
  claim computed from the numbers (never written by hand);
- ``results.json`` — every number of the report, the budgets, the designs' provenance,
  the claims and the timings;
- ``fig*.png`` — Figures 4–10 and the comparisons beyond the paper;
- ``designs/*.json`` — the designed inputs (profile format /1) the run used.

Designs are the expensive part. A design is taken, in this order, from the profile
``designs_dir`` given by ``--designs``, the shipped ``auv_excite/signals/designs/``, the
output folder of an earlier run, or designed now (always with ``--redesign``); the report
says which. A reused profile must match the model, robustness and criterion asked for.

``--quick`` runs the same code with fewer PSO particles/iterations, prior samples and
Monte Carlo runs (:data:`QUICK`); the full budget is :data:`FULL`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from auv_excite.core.documents import DocumentError, is_number, lookup, read_json_file
from auv_excite.core.files import check_not_input, check_output_path, same_file, write_atomic
from auv_excite.design.information import analyse, criterion, fisher_information, relative_crlb
from auv_excite.design.problem import (
    ChannelSpec,
    DesignError,
    DesignProblem,
    design,
    save_design_profile,
    warm_start_positions,
)
from auv_excite.design.pso import PenaltySchedule, PSOOptions
from auv_excite.identification.evaluation import Experiment, MonteCarloConfig, monte_carlo
from auv_excite.models import build_model
from auv_excite.models.noise import NoiseModel
from auv_excite.models.sensitivity import output_gram, output_sensitivities, output_sensitivities_fd
from auv_excite.models.simulation import simulate
from auv_excite.models.vehicle import load_vehicle
from auv_excite.reproduce.claims import compute_claims
from auv_excite.reproduce.options import FULL, QUICK, Budget, ReproduceError, ReproduceOptions
from auv_excite.reproduce.render import render_report
from auv_excite.reproduce.results import (
    BackedOffOptimal,
    DesignRecord,
    FiniteDifferenceCheck,
    MonteCarloTable,
    PairedDifference,
    PairedRU,
    ReproductionResults,
    SensitivityCheck,
    SixdofInputScore,
    SixdofStudy,
    SwayInputScore,
    SwayStudy,
)
from auv_excite.signals import time_grid
from auv_excite.signals.designs import shipped_design, shipped_designs
from auv_excite.signals.profiles import load_profile
from auv_excite.signals.standard import standard_input

__all__ = [
    "DESIGN_KEYS",
    "DESIGN_SEED_OFFSET",
    "FULL",
    "QUICK",
    "Budget",
    "ReproduceError",
    "ReproduceOptions",
    "ReproductionResults",
    "reproduce",
    "rerender",
    "backed_off_input",
    "compute_claims",
    "design_problem",
    "initial_positions",
    "measured_vdot",
    "measured_vdot_kept",
    "paired_difference",
    "prior_draws",
    "trace_per_draw",
]

#: The designs a reproduction uses, each reused from ``<folder>/<key>.json`` when it matches.
DESIGN_KEYS = ("sway-optimal", "sway-robust", "sway-minimax", "6dof-robust")
#: A design made in the run is seeded ``seed + DESIGN_SEED_OFFSET[key]``.
DESIGN_SEED_OFFSET = {"sway-optimal": 0, "sway-robust": 1, "sway-minimax": 2, "6dof-robust": 3}
_DT, _T = 0.05, 60.0
_VDOT_BOUND = 0.05  # [m/s²] sway constraint, Eq. 22
_MAX_NFEV = 300  # per 6-DOF fit; converged fits need ~25, the rest are counted as failed
_QUADRATIC = ("Xuu", "Yvv", "Yrr", "Zww", "Zqq", "Kpp", "Mww", "Mqq", "Nvv", "Nrr")


class _Log:
    """Progress lines on stderr: ``[reproduce 12.3 s] message``."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.sections: dict[str, float] = {}

    def __call__(self, msg: str) -> None:
        print(
            f"[reproduce {time.perf_counter() - self.t0:7.1f} s] {msg}", file=sys.stderr, flush=True
        )

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0


def _num(x):
    """JSON-able float (None for NaN / inf)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


# --- designs -------------------------------------------------------------------------------


def design_problem(key: str, b: Budget):
    """The design problem the reproduction solves (or reuses a profile for) under ``key``.

    Parameters
    ----------
    key : str
        ``"sway-optimal"`` (robustness none), ``"sway-robust"`` (Bayesian),
        ``"sway-minimax"`` or ``"6dof-robust"`` (four fins [rad] and X_prop [N], D-optimal,
        Bayesian, noise from each input's own RMS).
    b : Budget
        The prior sample counts k [-] and the re-scoring and check draws [-] come from it;
        the PSO budget does not (it is an option of the design run).

    Returns
    -------
    DesignProblem
        ``studies/design_6dof_xprop.py`` designs ``design_problem("6dof-robust", FULL)``,
        the shipped 6-DOF design.
    """

    if key.startswith("sway"):
        robust = {"sway-optimal": "none", "sway-robust": "bayesian", "sway-minimax": "minimax"}
        return DesignProblem(
            model="sway",
            robustness=robust[key],
            samples=b.sway_samples,
            rescore_samples=b.rescore,
            check_samples=b.check,
        )
    # Four fins plus the thrust (within ±50 N of trim): with the thrust held at trim the
    # surge derivatives are barely excited (MODEL.md §7), and no fin input can beat the
    # zigzag on them. D-optimal, not the paper's A-optimal: tr(M_rel⁻¹) is dominated by
    # the nearly unidentifiable Y_r|r|, Z_q|q| (relative CRLB ~1e4 %) and spends nothing on
    # the heave added masses, which the zigzag's sustained pitch oscillation determines
    # well (A-optimal: 27-28 of 30 better than the zigzag); log det is invariant to the
    # parameters' scaling and improves all of them. The noise is each input's own RMS/30,
    # the convention Table 5 compares with (MODEL.md §8). The shipped design
    # (studies/design_6dof_xprop.py) is this problem with the FULL budget.

    d10 = math.radians(10.0)
    fins = ("delta_rT", "delta_rB", "delta_sR", "delta_sL")
    channels = tuple(ChannelSpec(c, d10, segments=20, min_hold=1.0) for c in fins)
    band = load_vehicle("hydrolab300").value("X_prop_band")  # the thrust's band [N]
    channels += (ChannelSpec("X_prop", band, segments=20, min_hold=1.0),)
    return DesignProblem(
        model="6dof",
        channels=channels,
        criterion="det",
        noise="own",
        robustness="bayesian",
        samples=b.sixdof_samples,
        constraint_samples=b.sixdof_constraint_samples,
        rescore_samples=max(10, b.rescore // 5),
        check_samples=b.check,
    )


def _shipped(key: str) -> Path | None:
    """The shipped design profile ``key`` (:data:`DESIGN_KEYS`), None if none is shipped."""
    return shipped_design(key) if key in shipped_designs() else None


def _matches(profile, problem) -> bool:
    """Whether a saved design answers ``problem``: same model, vehicle, grid, channels (with
    their bounds, levels and holds), robustness and criterion. Sample counts and the PSO
    budget may differ (they say how well, not what, was designed)."""

    got = lookup(profile.design, "problem")
    got = got if isinstance(got, dict) else {}
    want = [dataclasses.asdict(c) for c in problem.channels]
    return (
        profile.model == problem.model
        and got.get("vehicle", profile.vehicle) == problem.vehicle
        and abs(profile.sample_period - problem.sample_period) < 1e-12
        and abs(profile.duration - problem.horizon) < 1e-6
        and tuple(profile.channels) == tuple(c.name for c in problem.channels)
        and got.get("channels") == want
        and got.get("robustness") == problem.robustness
        and got.get("criterion", "trace") == problem.criterion
        and got.get("noise", "own") == problem.noise
    )


def initial_positions(problem, n: int, rng: np.random.Generator) -> np.ndarray:
    """Seed positions of a PSO swarm: random holds, levels within ±30 % of each bound.

    Small steps keep the output constraints, so the swarm starts with feasible particles.

    Parameters
    ----------
    problem : DesignProblem
        Its channels give the bounds [rad] [N] and the number of segments.
    n : int
        Particles to seed [-].
    rng : numpy.random.Generator
        Where the positions are drawn from.

    Returns
    -------
    numpy.ndarray
        Positions [n, 2 · Σ segments]: per channel its levels [rad] [N], then its hold
        fractions [-] in [0, 1).
    """
    cols = []
    for spec in problem.channels:
        cols.append(rng.uniform(-0.3 * spec.bound, 0.3 * spec.bound, (n, spec.segments)))
        cols.append(rng.uniform(0.0, 1.0, (n, spec.segments)))
    return np.concatenate(cols, axis=1)


def _obtain_design(key: str, opts: ReproduceOptions, log: _Log, seeds=()):
    """The profile for ``key`` and its :class:`DesignRecord` (reused or designed now).

    ``seeds``: profiles whose final PSO positions join the initial swarm when ``key`` is
    designed now (the optimal design starts from the robust ones: any design feasible at
    nominal is a candidate of the nominal problem, so the optimal one can only be better
    there, as it must be by definition)."""

    b = opts.budget
    problem = design_problem(key, b)
    target = opts.out / "designs" / f"{key}.json"
    if not opts.redesign:
        places = [
            ("--designs", None if opts.designs_dir is None else opts.designs_dir / f"{key}.json"),
            ("shipped", _shipped(key)),
            ("earlier run in the output folder", target),
        ]
        for source, path in places:
            if path is None or not path.is_file():
                continue
            prof = load_profile(path)
            if not _matches(prof, problem):
                log(f"{key}: {path} does not match the problem asked for; not reused")
                continue
            if not same_file(path, target):
                write_atomic(target, path.read_bytes(), f"--out designs/{key}.json")
            d = prof.design
            log(f"{key}: reusing {path} ({source})")
            return prof, DesignRecord(
                key=key,
                criterion=problem.criterion,
                noise=problem.noise,
                source=f"reused ({source})",
                path=str(path),
                method=str(d.get("design_method", "pso")),
                pso=d.get("pso"),
                seed=d.get("seed"),
                wall_time_s=d.get("wall_time_s"),
                criterion_expected=lookup(d, "criterion", "expected"),
                criterion_nominal=lookup(d, "criterion", "nominal"),
                constraint_satisfaction=lookup(d, "constraint_satisfaction", "fraction"),
            )
    sway = problem.model == "sway"
    pso = PSOOptions(
        particles=b.sway_particles if sway else b.sixdof_particles,
        iterations=b.sway_iterations if sway else b.sixdof_iterations,
        penalty=PenaltySchedule(scale=10.0),
    )
    seed = opts.seed + DESIGN_SEED_OFFSET[key]
    x0 = initial_positions(
        problem, max(1, pso.particles // 4), np.random.default_rng([opts.seed, 99])
    )
    for prof in seeds:
        try:
            x0 = np.concatenate([warm_start_positions([prof], problem), x0])[: pso.particles]
            log(f"{key}: swarm seeded with where {prof.name} ended")
        except DesignError as exc:
            log(f"{key}: not seeded with {prof.name}: {exc}")
    log(
        f"{key}: designing ({pso.particles} particles x {pso.iterations} iterations, "
        f"robustness {problem.robustness}, k = {problem.samples})"
    )
    res = design(problem, pso=pso, rng=seed, progress=True, workers=opts.workers, x_init=x0)
    save_design_profile(res, target)
    prof = load_profile(target)
    return prof, DesignRecord(
        key=key,
        criterion=problem.criterion,
        noise=problem.noise,
        source="designed in this run",
        path=str(target),
        method=str(res.design_block["design_method"]),
        pso=pso.to_dict(),
        seed=seed,
        wall_time_s=res.wall_time,
        criterion_expected=res.criterion_expected,
        criterion_nominal=res.criterion_nominal,
        constraint_satisfaction=res.constraint_satisfaction,
        maxcv=res.pso.maxcv,
    )


# --- helpers over the library --------------------------------------------------------------


def _expected_criterion(model, u, thetas, noise) -> tuple[float, float]:
    """Mean and max of tr(M_rel⁻¹) over parameter draws ``thetas`` [K, p] (relative to
    each draw) for the input u [N, m]."""
    v = trace_per_draw(model, u, thetas, noise)
    return float(np.mean(v)), float(np.max(v))


def paired_difference(a, b) -> PairedDifference:
    """Means of two per-draw arrays and of their paired difference, with its standard error.

    The draws are common to both, so the difference is far better resolved than either mean.

    Parameters
    ----------
    a, b : array_like
        One value per draw [K], in any unit (the same for both); a draw where either is not
        finite is left out of every number.

    Returns
    -------
    PairedDifference
        ``a`` and ``b`` (the means), ``diff`` (mean of b − a), ``diff_se`` (its standard
        error, None for fewer than 2 draws), all in the unit of the inputs (None without a
        draw), and ``n``, the draws used [-].
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ok = np.isfinite(a) & np.isfinite(b)
    d = b[ok] - a[ok]
    n = int(ok.sum())
    return PairedDifference(
        a=float(np.mean(a[ok])) if n else None,
        b=float(np.mean(b[ok])) if n else None,
        diff=float(np.mean(d)) if n else None,
        diff_se=float(np.std(d, ddof=1) / math.sqrt(n)) if n > 1 else None,
        n=n,
    )


def trace_per_draw(model, u, thetas, noise) -> np.ndarray:
    """The A-criterion tr(M_rel⁻¹) of an input at each parameter draw.

    Parameters
    ----------
    model : Model
        The model (``build_model("sway")``, ...); sample period 0.05 s.
    u : numpy.ndarray
        The input [N, m] [rad] [N].
    thetas : numpy.ndarray
        Parameter draws [K, p] (SI units); M_rel is relative to each draw.
    noise : NoiseModel or array_like
        A :class:`~auv_excite.models.noise.NoiseModel` (σ from each draw's own outputs, as the
        Monte Carlo adds it) or a fixed σ [ny] in the outputs' units (the design's known R,
        as the designer scores).

    Returns
    -------
    numpy.ndarray
        tr(M_rel⁻¹) [K] [-].
    """

    y, G = output_gram(model, np.broadcast_to(u, (thetas.shape[0], *u.shape)), _DT, thetas)
    if isinstance(noise, NoiseModel):
        sigma = noise.sigma(y)
    else:
        sigma = np.broadcast_to(np.asarray(noise, dtype=float), (thetas.shape[0], G.shape[1]))
    M = np.einsum("kc,kcpq->kpq", 1.0 / sigma**2, G)
    return np.array([criterion(M[j], thetas[j], "trace") for j in range(thetas.shape[0])])


def measured_vdot(model, u, thetas, noise_draws) -> np.ndarray:
    """The sway model's *measured* v̇ for an input at each parameter draw.

    The noise is the Monte Carlo's, on which it checks the constraint: standard normal
    draws scaled to SNR 30 on each run's own RMS.

    Parameters
    ----------
    model : Model
        The sway model (``build_model("sway")``); sample period 0.05 s.
    u : numpy.ndarray
        The rudder input [N, 1] [rad].
    thetas : numpy.ndarray
        Parameter draws [K, p] (SI units).
    noise_draws : numpy.ndarray
        Standard normal draws [K, N] [-], one per run and sample.

    Returns
    -------
    numpy.ndarray
        Measured v̇ [K, N] [m/s²].
    """

    y = simulate(model, np.broadcast_to(u, (thetas.shape[0], *u.shape)), _DT, thetas).y
    iv = model.output_names.index("vdot")
    return y[..., iv] + noise_draws * NoiseModel(snr=30.0).sigma(y)[:, iv, None]


def measured_vdot_kept(model, u, thetas, noise_draws, bound: float = _VDOT_BOUND) -> np.ndarray:
    """Whether the measured v̇ keeps its envelope at every sample, per parameter draw.

    Parameters
    ----------
    model, u, thetas, noise_draws
        As for :func:`measured_vdot`: the sway model, the input [N, 1] [rad], the draws
        [K, p] and the standard normal noise draws [K, N] [-].
    bound : float
        The envelope |v̇| <= ``bound`` [m/s²] (Eq. 22: 0.05).

    Returns
    -------
    numpy.ndarray
        [K] bool: True where the measured v̇ stays within the bound at every sample.
    """
    return np.all(np.abs(measured_vdot(model, u, thetas, noise_draws)) <= bound, axis=1)


def backed_off_input(model, u, thetas, noise_draws, kept: float) -> tuple[float, float, np.ndarray]:
    """An input scaled down about the neutral input until it keeps the envelope on enough draws.

    What a test engineer without a robust design would fly: u0 + s · (u − u0) with the
    scaling s in [0.5, 1] found by bisection to 0.001, so it is the largest such s where the
    kept share falls with s (which it does in practice, not by construction). The envelope
    is that of :func:`measured_vdot_kept` (|v̇| <= 0.05 m/s² on the measured v̇).

    Parameters
    ----------
    model, u, thetas, noise_draws
        The sway model and the input to scale [N, 1] [rad]; the parameter draws [K, p] and
        the noise draws [K, N] [-] on which the share is counted (:func:`measured_vdot`).
    kept : float
        The share of draws [-] that must keep the envelope, in (0, 1].

    Returns
    -------
    tuple of (float, float, numpy.ndarray)
        s [-], the share of draws kept at s [-], and the scaled input [N, 1] [rad].

    Raises
    ------
    ReproduceError
        Where even s = 0.5 does not keep the envelope on ``kept`` of the draws.
    """
    u0 = np.asarray(model.u0, dtype=float)
    shares: dict[float, float] = {}  # each scaling simulated once

    def share(s: float) -> float:
        if s not in shares:
            kept_s = measured_vdot_kept(model, u0 + s * (u - u0), thetas, noise_draws)
            shares[s] = float(np.mean(kept_s))
        return shares[s]

    lo, hi = 0.5, 1.0
    if (low := share(lo)) < kept:
        raise ReproduceError(
            f"scaled by {lo}, the design keeps |v̇| <= {_VDOT_BOUND} m/s² on only "
            f"{100 * low:.1f} % of the draws (< {100 * kept:g} % asked for)"
        )
    if share(hi) >= kept:
        lo = hi
    while hi - lo > 1e-3:  # share(lo) >= kept throughout
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if share(mid) >= kept else (lo, mid)
    return lo, share(lo), u0 + lo * (u - u0)


def prior_draws(model, k: int, rng) -> np.ndarray:
    """Parameter draws uniform in the model's prior box.

    Parameters
    ----------
    model : Model
        Its ``prior_bounds()`` give the box (±25 % of |nominal| for the shipped vehicle).
    k : int
        Draws [-].
    rng : numpy.random.Generator
        Where they are drawn from.

    Returns
    -------
    numpy.ndarray
        θ [k, p] (SI units of each parameter).
    """
    lo, hi = model.prior_bounds()
    return rng.uniform(lo, hi, (k, lo.size))


# --- the sway study (Figs. 4–7, Tables 2–3, minimax, input comparison) ---------------------


def _sway(opts: ReproduceOptions, log: _Log) -> tuple[dict[str, DesignRecord], SwayStudy]:
    """The sway designs it used and the sway study; draws Figs. 4–7 and the comparisons."""
    from auv_excite.reproduce import figures as F  # loads matplotlib (heavy): only when drawing

    b, out = opts.budget, opts.out
    model = build_model("sway")
    names = list(model.parameter_names)
    t = time_grid(_T, _DT)
    profs, designs = {}, {}
    # Continuation from the strictest problem to the most relaxed: every minimax-feasible
    # design is a candidate of the Bayesian problem, and every design that keeps the
    # envelope under the prior is one of the nominal problem, so each swarm starts from
    # where the stricter ones ended (and can only do better on its own criterion).
    warm = {"sway-robust": ("minimax",), "sway-optimal": ("robust", "minimax")}
    for key in ("sway-minimax", "sway-robust", "sway-optimal"):
        seeds = [profs[k] for k in warm.get(key, ())]
        profs[key.split("-")[1]], designs[key] = _obtain_design(key, opts, log, seeds)
    order = ("sway-optimal", "sway-robust", "sway-minimax")  # the report's order
    designs = {k: designs[k] for k in order}
    u = {k: p.u for k, p in profs.items()}
    F.plot_inputs(
        t,
        {k: u[k] for k in ("optimal", "robust")},
        ["δr"],
        out / "fig4_sway_designs.png",
        "Fig. 4 — designed APRBS rudder inputs (sway)",
    )
    ys = {k: simulate(model, u[k], _DT).y for k in ("optimal", "robust")}
    F.plot_sway_responses(t, ys, _VDOT_BOUND, out / "fig5_sway_responses.png")
    nominal_peak_vdot = {k: float(np.max(np.abs(y[:, 1]))) for k, y in ys.items()}

    tables = {}
    for tag, unc, seed in (("table2", 0.0, opts.seed + 10), ("table3", 0.25, opts.seed + 11)):
        tables[tag] = {}
        for k in ("optimal", "robust"):
            log(f"sway {tag}: Monte Carlo, {k} design, {b.sway_runs} runs, ±{100 * unc:g} %")
            cfg = MonteCarloConfig(runs=b.sway_runs, uncertainty=unc, seed=seed)
            tables[tag][k] = monte_carlo(
                Experiment.from_profile(profs[k]), cfg, workers=opts.workers, progress=True
            )
    table2 = {k: MonteCarloTable.from_result(v) for k, v in tables["table2"].items()}
    table3 = {k: MonteCarloTable.from_result(v) for k, v in tables["table3"].items()}

    t3 = tables["table3"]
    peaks, ru = {}, {}
    for k, r in t3.items():
        th = r.array("theta_true")
        peaks[k] = np.max(np.abs(simulate(model, u[k], _DT, th).y[..., 1]), axis=1)
        ru[k] = 100.0 * r.array("crlb_std_hat") / np.abs(r.array("theta_hat"))
    F.plot_constraint(
        {k: r.constraint_kept for k, r in t3.items()},
        {k: r.constraint_checked for k, r in t3.items()},
        peaks,
        _VDOT_BOUND,
        out / "fig6_sway_constraint.png",
    )
    F.plot_ru(ru, names, out / "fig7_sway_ru.png")
    F.plot_normalised_errors(
        {
            k: (r.array("theta_hat") - r.array("theta_true")) / r.array("crlb_std_hat")
            for k, r in t3.items()
        },
        names,
        out / "fig_sway_normalised_errors.png",
        "Reported uncertainty, sway: normalised errors of each run's estimate by the CRLB it "
        "reports, θ drawn from ±25 %",
    )
    # Both campaigns draw run i's θ and noise from the same seed, so the runs pair up: the
    # difference of RU, run by run, says whether the designs differ at all.
    same_theta = np.array_equal(t3["optimal"].array("theta_true"), t3["robust"].array("theta_true"))
    conv = {k: np.array([rec.converged for rec in r.records]) for k, r in t3.items()}
    both = conv["optimal"] & conv["robust"]
    paired_ru = PairedRU(
        paired=bool(same_theta),
        parameters={
            n: paired_difference(
                np.where(both, ru["optimal"][:, j], np.nan),
                np.where(both, ru["robust"][:, j], np.nan),
            )
            for j, n in enumerate(names)
        },
    )
    common_criterion, backed_off = None, None
    # The designs' own objective, expected tr(M_rel⁻¹) with their known R, on common draws.
    sig = [lookup(profs[k].design, "criterion", "sigma") for k in ("optimal", "robust")]
    if all(
        isinstance(v, list) and len(v) == len(sig[0]) and all(map(is_number, v)) for v in sig
    ) and np.allclose(sig[0], sig[1], rtol=1e-12):
        common = prior_draws(model, b.rescore, np.random.default_rng([opts.seed, 22]))
        tr = {k: trace_per_draw(model, u[k], common, sig[0]) for k in ("optimal", "robust")}
        common_criterion = paired_difference(tr["optimal"], tr["robust"])
        # What flying the optimal design safely would take: its deflections scaled down until
        # the measured v̇ keeps the bound on 99 % of the same draws (one noise draw each).
        noise_draws = np.random.default_rng([opts.seed, 23]).standard_normal(
            (common.shape[0], u["optimal"].shape[0])
        )
        try:
            scale, share, u_back = backed_off_input(model, u["optimal"], common, noise_draws, 0.99)
        except ReproduceError as exc:  # an optimal design that cannot be flown safely at all
            log(f"sway: no backed-off optimal design: {exc}")
            scale = None
        if scale is not None:
            backed_off = BackedOffOptimal(
                kept_target=0.99,
                scale=scale,
                kept=share,
                kept_unscaled=float(
                    np.mean(measured_vdot_kept(model, u["optimal"], common, noise_draws))
                ),
                kept_robust=float(
                    np.mean(measured_vdot_kept(model, u["robust"], common, noise_draws))
                ),
                paired=paired_difference(
                    trace_per_draw(model, u_back, common, sig[0]), tr["robust"]
                ),
            )
    peak_quantiles = {
        k: [float(q) for q in np.percentile(v, [50, 90, 99, 100])] for k, v in peaks.items()
    }

    # Beyond the paper: standard inputs of the same length and bounds, and the minimax design.
    log("sway: information of the standard inputs and the minimax design")
    noise = NoiseModel()
    inputs = {"optimal": u["optimal"], "robust": u["robust"], "minimax": u["minimax"]}
    for kind in ("aprbs", "prbs", "multisine", "3211", "zigzag"):
        inputs[kind] = standard_input(kind, model, t, rng=opts.seed + 20)
    thetas = prior_draws(model, b.prior_draws * 10, np.random.default_rng([opts.seed, 21]))
    comp = {}
    for k, uk in inputs.items():
        a = analyse(model, uk, _DT, noise=noise)
        mean, worst = _expected_criterion(model, uk, thetas, noise)
        peak = np.max(np.abs(simulate(model, uk, _DT, thetas).y[..., 1]), axis=1)
        comp[k] = SwayInputScore(
            relative_crlb_percent=dict(zip(names, map(float, a.relative_crlb_percent))),
            trace_nominal=float(a.criteria["trace"]),
            trace_expected=mean,
            trace_worst=worst,
            peak_vdot_nominal=float(np.max(np.abs(a.y[:, 1]))),
            constraint_fraction_prior=float(np.mean(peak <= _VDOT_BOUND)),
        )
    F.plot_crlb_bars(
        names,
        {k: np.array(list(v.relative_crlb_percent.values())) for k, v in comp.items()},
        out / "fig_sway_inputs_crlb.png",
        "Sway: relative CRLB at nominal, designed vs standard inputs (60 s, ±10°)",
    )
    return designs, SwayStudy(
        nominal_peak_vdot=nominal_peak_vdot,
        table2=table2,
        table3=table3,
        inputs=comp,
        prior_draws=int(thetas.shape[0]),
        table3_paired_ru=paired_ru,
        expected_criterion_common=common_criterion,
        backed_off_optimal=backed_off,
        table3_peak_vdot_quantiles=peak_quantiles,
    )


# --- the 6-DOF study (Figs. 8–10, Tables 4–5) ----------------------------------------------


def _sixdof(opts: ReproduceOptions, log: _Log) -> tuple[DesignRecord, SixdofStudy]:
    """The 6-DOF design it used and the 6-DOF study; draws Figs. 8–10 and the comparisons."""
    from auv_excite.reproduce import figures as F  # loads matplotlib (heavy): only when drawing

    b, out = opts.budget, opts.out
    t = time_grid(_T, _DT)
    prof, record = _obtain_design("6dof-robust", opts, log)
    # Every input of the comparison drives the design's channels (the zigzag and the
    # standard inputs hold or vary the thrust as the catalogue says).
    model = prof.build_model()
    names = list(model.parameter_names)
    chans = [c.replace("delta_", "δ") for c in model.input_names]
    F.plot_inputs(
        t,
        {"robust": prof.u},
        chans,
        out / "fig8_6dof_design.png",
        "Fig. 8 — robust APRBS inputs (6-DOF: fins and thrust)",
    )
    log("6dof: zigzag manoeuvre (closed loop on the nominal vehicle)")
    uz = standard_input("zigzag", model, t)
    yz = simulate(model, uz, _DT).y
    F.plot_zigzag(
        t, uz, yz, list(model.input_names), list(model.output_names), out / "fig9_zigzag.png"
    )
    noise = NoiseModel()
    log("6dof: Fisher information of the robust design, the zigzag and standard inputs")
    inputs = {"robust": prof.u, "zigzag": uz}
    for kind in ("aprbs", "prbs", "multisine", "3211"):
        inputs[kind] = standard_input(kind, model, t, rng=opts.seed + 30)
    thetas = prior_draws(model, b.prior_draws, np.random.default_rng([opts.seed, 31]))
    comp = {}
    iphi, ith = model.output_names.index("phi"), model.output_names.index("theta")
    for k, uk in inputs.items():
        a = analyse(model, uk, _DT, noise=noise)
        mean, worst = _expected_criterion(model, uk, thetas, noise)
        comp[k] = SixdofInputScore(
            relative_crlb_percent=dict(zip(names, map(_num, a.relative_crlb_percent))),
            trace_nominal=_num(a.criteria["trace"]),
            trace_expected=_num(mean),
            trace_worst=_num(worst),
            peak_phi_deg=float(np.degrees(np.max(np.abs(a.y[:, iphi])))),
            peak_theta_deg=float(np.degrees(np.max(np.abs(a.y[:, ith])))),
        )
    rel = {
        k: np.array([np.nan if v is None else v for v in comp[k].relative_crlb_percent.values()])
        for k in comp
    }
    F.plot_crlb_bars(
        names,
        {"zigzag": rel["zigzag"], "robust": rel["robust"]},
        out / "fig9b_6dof_crlb_zigzag_vs_robust.png",
        "Table 5 / Fig. 9 — relative CRLB, zigzag vs robust design (6-DOF)",
    )
    F.plot_crlb_bars(
        names,
        rel,
        out / "fig_6dof_inputs_crlb.png",
        "6-DOF: relative CRLB at nominal, robust vs standard inputs (60 s, ±10°)",
    )

    mc = {}
    for k, uk in (("robust", prof.u), ("zigzag", uz)):
        log(f"6dof table 4: Monte Carlo, {k} input, {b.sixdof_runs} runs at nominal")
        exp = Experiment.from_model(model, uk, _DT)
        cfg = MonteCarloConfig(runs=b.sixdof_runs, seed=opts.seed + 40, max_nfev=_MAX_NFEV)
        # Threads share one compiled estimator (a process pool compiles the 6-DOF
        # Jacobian once per worker, tens of seconds each); JAX releases the GIL.
        with ThreadPoolExecutor(max_workers=opts.workers) as ex:
            mc[k] = monte_carlo(exp, cfg, executor=ex, chunk_size=1, progress=True)
    F.plot_coverage(
        {k: [p.coverage_95 for p in v.parameters] for k, v in mc.items()},
        {k: v.converged for k, v in mc.items()},
        names,
        out / "fig_6dof_coverage.png",
        "Reported uncertainty, 6-DOF at nominal: coverage of each run's 95 % interval",
    )
    qi = [names.index(n) for n in _QUADRATIC]
    F.plot_estimate_distributions(
        list(_QUADRATIC),
        model.theta_nominal[qi],
        {k: v.array("theta_hat")[:, qi] for k, v in mc.items()},
        out / "fig10_nonlinear_damping.png",
    )
    table4 = {k: MonteCarloTable.from_result(v) for k, v in mc.items()}
    return record, SixdofStudy(inputs=comp, table4=table4)


# --- exact vs finite-difference sensitivities ----------------------------------------------


def _sensitivities(opts: ReproduceOptions, log: _Log) -> dict[str, SensitivityCheck]:
    """Exact vs finite-difference sensitivities of the robust designs at nominal, per model."""
    noise = NoiseModel()
    rows = {}
    cases = [("sway", "sway-robust", ("rk4", "solve_ivp")), ("6dof", "6dof-robust", ("rk4",))]
    for kind, key, methods in cases:
        prof = load_profile(opts.out / "designs" / f"{key}.json")
        model, u = prof.build_model(), prof.u
        output_sensitivities(model, u, _DT)  # compiled (and warm) before timing
        t0 = time.perf_counter()
        y, S = output_sensitivities(model, u, _DT)
        t_exact = time.perf_counter() - t0
        sigma = noise.sigma(y)
        rc = relative_crlb(fisher_information(S, sigma), model.theta_nominal)
        fd = {}
        for method in methods:
            log(f"sensitivities: {kind}, finite differences through {method}")
            output_sensitivities_fd(model, u[:20], _DT, integrator=method)  # compile
            t0 = time.perf_counter()
            _, Sf = output_sensitivities_fd(model, u, _DT, integrator=method)
            t_fd = time.perf_counter() - t0
            scale = np.max(np.abs(S), axis=(0, 1))
            err = np.max(np.abs(Sf - S), axis=(0, 1)) / np.where(scale > 0, scale, 1.0)
            rf = relative_crlb(fisher_information(Sf, sigma), model.theta_nominal)
            fd[method] = FiniteDifferenceCheck(
                seconds=t_fd,
                cost_ratio=t_fd / max(t_exact, 1e-9),
                max_relative_difference=float(np.max(err)),
                max_crlb_difference_percent=float(np.nanmax(100 * np.abs(rf / rc - 1))),
            )
        rows[kind] = SensitivityCheck(exact_s=t_exact, fd=fd)
    return rows


# --- driver --------------------------------------------------------------------------------


def reproduce(
    opts: ReproduceOptions, *, command: str = "auv-excite reproduce"
) -> ReproductionResults:
    """Run the reproduction; writes report.md, results.json and figures into ``opts.out``.

    Returns
    -------
    ReproductionResults
        The results, claims computed (``to_dict()`` is the content of results.json).
    """

    log = _Log()
    # the report's files can be written: checked now, not after the whole run
    for name in ("results.json", "report.md"):
        check_output_path(opts.out / name, f"--out {name}")
    if not opts.redesign:  # the profiles it may reuse are inputs that no output may replace
        given = opts.designs_dir
        inputs = {
            "--designs profile": None
            if given is None
            else [given / f"{k}.json" for k in DESIGN_KEYS],
            "shipped design": [_shipped(k) for k in DESIGN_KEYS],
        }
        for name in ("results.json", "report.md", *(f"designs/{k}.json" for k in DESIGN_KEYS)):
            check_not_input(opts.out / name, inputs, f"--out {name}")
    (opts.out / "designs").mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    designs, sway = _sway(opts, log)
    timings["sway"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    designs["6dof-robust"], sixdof = _sixdof(opts, log)
    timings["6dof"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sensitivities = _sensitivities(opts, log)
    timings["sensitivities"] = time.perf_counter() - t0
    res = ReproductionResults(
        command=command,
        quick=opts.quick,
        seed=opts.seed,
        budget=opts.budget,
        cpus=os.cpu_count(),
        designs=designs,
        sway=sway,
        sixdof=sixdof,
        timings_s=timings,
        sensitivities=sensitivities,
    )
    res = dataclasses.replace(res, claims=compute_claims(res), wall_time_s=log.elapsed())
    _write_results(opts.out, res.to_dict(), render_report(res))
    log(
        f"wrote {opts.out / 'report.md'} and results.json; "
        f"{sum(c.reproduced for c in res.claims)}/{len(res.claims)} claims reproduced"
    )
    return res


# What :func:`reproduce` always writes at the top of results.json.
_RESULTS_KEYS = ("command", "quick", "seed", "budget", "designs", "sway", "sixdof", "timings_s")


def rerender(out) -> ReproductionResults:
    """Recompute the claims from ``out/results.json`` and rewrite it and ``report.md``.

    Needs no matplotlib (the figures are not redrawn). Every number of results.json is
    written back as it was read; only its ``claims`` are replaced.

    Returns
    -------
    ReproductionResults
        The results read, with the claims recomputed.

    Raises
    ------
    ReproduceError
        If ``out/results.json`` is not UTF-8 JSON, or not a results.json written by
        ``auv-excite reproduce`` (an object missing what the report needs); nothing is
        rewritten then.
    """
    out = Path(out)
    path = out / "results.json"
    rerun = "rerun `auv-excite reproduce` without --report-only to write it"
    try:
        res = read_json_file(path, what="its text")
    except DocumentError as exc:
        raise ReproduceError(
            f"{str(path)!r} is not a results.json written by `auv-excite reproduce` ({exc}); "
            f"{rerun}"
        ) from None
    missing = [k for k in _RESULTS_KEYS if k not in res] if isinstance(res, dict) else None
    if missing is None or missing:
        got = f"missing key(s) {missing}" if missing else f"a JSON {type(res).__name__}"
        raise ReproduceError(
            f"{str(path)!r} is not a results.json written by `auv-excite reproduce` "
            f"({got}); {rerun}"
        )
    try:
        typed = ReproductionResults.from_dict(res)
        typed = dataclasses.replace(typed, claims=compute_claims(typed))
        report = render_report(typed)
    except (KeyError, IndexError, TypeError, AttributeError, ValueError, ArithmeticError) as exc:
        raise ReproduceError(
            f"{str(path)!r} is not a complete results.json written by `auv-excite reproduce` "
            f"({type(exc).__name__}: {exc}); {rerun}"
        ) from None
    res["claims"] = [c.to_dict() for c in typed.claims]
    _write_results(out, res, report)
    return typed


def _write_results(out: Path, res: dict, report: str) -> None:
    """results.json and report.md, each whole or not at all (see :func:`write_atomic`)."""
    write_atomic(out / "results.json", json.dumps(res, indent=1, default=_num) + "\n")
    write_atomic(out / "report.md", report)
