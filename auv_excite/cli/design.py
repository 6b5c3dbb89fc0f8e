"""``auv-excite design``: the command line of :mod:`auv_excite.design.problem`.

Arguments in the units people type (fin bounds in degrees: the edge), turned into a
:class:`~auv_excite.design.problem.DesignProblem` and
:class:`~auv_excite.design.pso.PSOOptions`; the design itself, its profile and its
progress bar are the library's.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from auv_excite.cli.common import (
    add_json_argument,
    add_quiet_argument,
    add_scheduler_argument,
    check_json,
    dask_cluster,
    emit_result,
    show_progress,
)
from auv_excite.core.files import check_not_input, check_output_path
from auv_excite.design.problem import (
    _CRITERIA,
    _NOISE,
    _ROBUST,
    _SAMPLING,
    METHODS,
    ChannelSpec,
    DesignError,
    DesignProblem,
    _default_channels,
    default_method,
    design,
    native_kernel_refusal,
    save_design_profile,
    warm_start_positions,
)
from auv_excite.design.pso import PenaltySchedule, PSOOptions
from auv_excite.design.refine import RefineOptions
from auv_excite.models import build_model
from auv_excite.models.vehicle import vehicle_file

__all__ = ["add_design_arguments", "channels_from_arguments", "run_design_cli"]

# The method `design` runs without --method is the library's default_method: "pso-native"
# (the PSO on the compiled sway kernel) for the sway model without --bias / --initial, else
# "pso" (at the budgets below the hybrid's expected criterion is not yet the PSO's,
# docs/performance.md). The swarm's default budget (particles, iterations) per method:
SWARM = {("sway", "pso"): (40, 200), ("6dof", "pso"): (30, 100),
         ("sway", "pso-native"): (40, 200),
         ("sway", "hybrid"): (20, 30), ("6dof", "hybrid"): (30, 10)}  # fmt: skip


def channels_from_arguments(
    model: str,
    names: str | None,
    segments: int | None,
    min_hold: float | None,
    fin_bound_deg: float = 10.0,
    vehicle: str = "hydrolab300",
) -> tuple[ChannelSpec, ...] | None:
    """Designed channels from the CLI: comma-separated names, fins ± ``fin_bound_deg``
    [deg] and the thrust within the vehicle's ``X_prop_band`` [N]; ``None`` (the paper's
    default channels) when nothing is given."""
    if names is None and segments is None and min_hold is None and fin_bound_deg == 10.0:
        return None
    defaults = _default_channels(model)
    seg = defaults[0].segments if segments is None else segments
    hold = defaults[0].min_hold if min_hold is None else min_hold
    chosen = [c.name for c in defaults] if names is None else [n.strip() for n in names.split(",")]

    built = build_model(model, vehicle)
    allowed = built.all_channels
    bad = [n for n in chosen if n not in allowed]
    if bad or not chosen:
        raise DesignError(f"--channels: unknown {bad} for model {model!r}; allowed {list(allowed)}")
    fin = math.radians(fin_bound_deg)
    band = built.vehicle.value("X_prop_band") if "X_prop" in chosen else None
    out = [
        ChannelSpec(n, band if n == "X_prop" else fin, segments=seg, min_hold=hold) for n in chosen
    ]
    return tuple(out)


def add_design_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``auv-excite design`` (degrees only here, at the edge)."""
    parser.add_argument("--model", choices=("sway", "6dof"), default="sway", help="model kind")
    parser.add_argument("--vehicle", default="hydrolab300", help="vehicle name or TOML path")
    parser.add_argument(
        "--robust", choices=_ROBUST, default="bayesian", help="robustness over the prior"
    )
    parser.add_argument(
        "--samples", type=int, default=None, help="k prior samples (default 20 sway, 8 6-DOF)"
    )
    parser.add_argument(
        "--method",
        choices=METHODS,
        default=None,
        help="pso: the swarm alone on the JAX kernels; pso-native: the same swarm on the "
        "compiled sway kernel (the same numbers to 1e-12 relative, several times faster); "
        "hybrid: a short swarm, then exact-gradient L-BFGS-B on the levels and switch times "
        "(default: pso-native for sway without --bias/--initial, else pso)",
    )
    for flag, what, i in (("--particles", "swarm size", 0), ("--iterations", "PSO moves", 1)):
        budget = ", ".join(f"{m} {meth} {SWARM[m, meth][i]}" for m, meth in SWARM)
        parser.add_argument(flag, type=int, default=None, help=f"{what} (default {budget})")
    parser.add_argument(
        "--refine-iterations",
        type=int,
        default=RefineOptions().iterations,
        help="hybrid: L-BFGS-B iterations per penalty round",
    )
    parser.add_argument(
        "--refine-rounds",
        type=int,
        default=RefineOptions().rounds,
        help="hybrid: penalty rounds (the weight grows tenfold from one to the next)",
    )
    parser.add_argument(
        "--channels",
        default=None,
        help="designed channels, comma-separated (default sway: delta_r; 6-DOF: the four "
        "fins; add X_prop to design the thrust within the vehicle's band)",
    )
    parser.add_argument(
        "--segments",
        type=int,
        default=None,
        help="APRBS levels per channel (default 15 sway, 12 6-DOF)",
    )
    parser.add_argument(
        "--min-hold", type=float, default=None, help="minimum hold [s] (default 1 sway, 2 6-DOF)"
    )
    parser.add_argument(
        "--fin-bound", type=float, default=10.0, help="fin bound about neutral [deg]"
    )
    parser.add_argument(
        "--warm-start",
        nargs="+",
        default=(),
        metavar="PROFILE",
        help="seed the swarm with where these designs ended (same channels)",
    )
    parser.add_argument(
        "--criterion", choices=_CRITERIA, default="trace", help="design criterion of the FIM"
    )
    parser.add_argument(
        "--noise",
        choices=_NOISE,
        default="reference",
        help="σ of the information: known, from a reference input, or each "
        "candidate's own RMS / SNR",
    )
    parser.add_argument(
        "--sampling", choices=_SAMPLING, default="lhs", help="how the prior samples are drawn"
    )
    parser.add_argument("--resample", action="store_true", help="redraw samples every iteration")
    parser.add_argument(
        "--bias", action="append", default=[], metavar="OUT",
        help="the fit will estimate this output's sensor offset: design for the derivatives' "
        "information with it marginalised; repeat or comma-separate",
    )  # fmt: skip
    parser.add_argument(
        "--initial", action="append", default=[], metavar="STATE",
        help="the fit will estimate this state's initial value: marginalised as --bias; "
        "repeat or comma-separate",
    )  # fmt: skip
    parser.add_argument(
        "--constraint-handling",
        choices=("penalty", "feasibility"),
        default="penalty",
        help="PSO constraint handling: penalty or feasibility rules",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the whole design")
    parser.add_argument("--checkpoint", default=None, help="PSO checkpoint file (.npz)")
    parser.add_argument("--resume", action="store_true", help="continue from --checkpoint")
    add_scheduler_argument(parser, "the population's evaluations")
    parser.add_argument("--out", required=True, help="profile JSON to write")
    add_json_argument(
        parser, "the summary (profile, criteria, constraint satisfaction, success)", default="-"
    )
    add_quiet_argument(parser)


def _warm_start_swarm(paths, problem: DesignProblem, particles: int):
    if not paths:
        return None
    x = warm_start_positions(paths, problem)
    if x.shape[0] > particles:
        raise DesignError(f"--warm-start: {x.shape[0]} profiles for a swarm of {particles}")
    return x


def _check_files(args: argparse.Namespace) -> None:
    """Refuse, before designing, an output or checkpoint the run could not write and a
    checkpoint it would overwrite; say so when --resume finds no checkpoint to continue."""

    check_output_path(args.out, "--out profile")
    inputs = {"--vehicle file": vehicle_file(args.vehicle), "--warm-start profile": args.warm_start}
    check_not_input(args.out, {**inputs, "--checkpoint file": args.checkpoint}, "--out profile")
    failed = _failed_design_path(Path(args.out))
    check_not_input(failed, inputs, "--out profile of a failed design")
    written = {"--out profile": args.out, "failed-design profile": failed}
    check_json(args, {**inputs, **written, "--checkpoint file": args.checkpoint})
    if args.checkpoint is None:
        if args.resume:
            raise DesignError("--resume needs --checkpoint FILE (the run to continue)")
        return
    ck = check_output_path(args.checkpoint, "--checkpoint")
    check_not_input(ck, {**inputs, "failed-design profile": failed}, "--checkpoint")
    if args.resume and not ck.is_file():
        # as minimize_pso: a job script may always pass --resume and simply be rerun
        print(
            f"auv-excite design: --resume: no checkpoint at {str(ck)!r} yet; starting a new "
            "run (its state is saved there)",
            file=sys.stderr,
        )
    if not args.resume and ck.exists():
        raise DesignError(
            f"--checkpoint {str(ck)!r} exists (an earlier run's state); add --resume to "
            "continue it, or give another file (or remove it) to start a new run"
        )


def _names(values, flag: str) -> tuple[str, ...]:
    """Names given to a repeatable, comma-separated flag, in order."""
    names = tuple(n.strip() for v in values for n in v.split(",") if n.strip())
    given = [n for n in names if "=" in n]
    if given:
        raise DesignError(
            f"{flag} {given[0]!r}: a design marginalises what the fit will estimate, so it "
            f"takes names only (a known value changes no information); got a value"
        )
    return names


def _failed_design_path(out: Path) -> Path:
    """Where a design that failed its constraints goes when ``out`` already holds a file:
    beside it, so that a good profile is not replaced by a failed one."""
    return out.with_name(f"{out.stem}.failed{out.suffix or '.json'}")


def run_design_cli(args: argparse.Namespace) -> int:
    """Run ``auv-excite design``; returns the exit status."""
    sway = args.model == "sway"
    try:
        _check_files(args)
        channels = channels_from_arguments(
            args.model, args.channels, args.segments, args.min_hold, args.fin_bound, args.vehicle
        )
        problem = DesignProblem(
            model=args.model,
            vehicle=args.vehicle,
            channels=channels,
            criterion=args.criterion,
            noise=args.noise,
            robustness=args.robust,
            samples=args.samples if args.samples is not None else (20 if sway else 8),
            sampling=args.sampling,
            resample=args.resample,
            nuisance_biases=_names(args.bias, "--bias"),
            nuisance_states=_names(args.initial, "--initial"),
        )
        method = args.method or default_method(problem)
        if (args.model, method) not in SWARM:
            raise DesignError(f"--method {method}: {native_kernel_refusal(problem)}; use "
                              "--method pso")  # fmt: skip
        particles, iterations = SWARM[args.model, method]
        pso = PSOOptions(
            particles=args.particles if args.particles is not None else particles,
            iterations=args.iterations if args.iterations is not None else iterations,
            constraint_handling=args.constraint_handling,
            penalty=PenaltySchedule(scale=10.0),
        )
        refine = RefineOptions(iterations=args.refine_iterations, rounds=args.refine_rounds)
        with dask_cluster(args.scheduler, DesignError) as (executor, threads):
            result = design(
                problem,
                pso=pso,
                rng=args.seed,
                progress=show_progress(args),
                checkpoint=args.checkpoint,
                resume=args.resume,
                x_init=_warm_start_swarm(args.warm_start, problem, pso.particles),
                method=method,
                refine=refine,
                executor=executor,
                tasks=threads or None,
            )
        out = Path(args.out)
        if not result.pso.success and out.exists():
            out = _failed_design_path(out)
            print(
                f"auv-excite design: the design failed (max violation {result.pso.maxcv:.3g}); "
                f"{args.out} is left as it was and the design is written to {out}",
                file=sys.stderr,
            )
        out = save_design_profile(result, out)
    except (ValueError, OSError) as exc:
        print(f"auv-excite design: error: {exc}", file=sys.stderr)
        return 2
    doc = {
        "profile": str(out),
        "criterion_expected": result.criterion_expected,
        "criterion_nominal": result.criterion_nominal,
        "constraint_satisfaction": result.constraint_satisfaction,
        "maxcv": result.pso.maxcv,
        "success": result.pso.success,
        "method": method,
        "wall_time_s": round(result.wall_time, 2),
    }
    table = (
        f"design {'succeeded' if result.pso.success else 'FAILED its constraints'}: {out}\n"
        f"  criterion expected {result.criterion_expected:.5g}, nominal "
        f"{result.criterion_nominal:.5g}; constraints kept in "
        f"{100 * result.constraint_satisfaction:.1f} % of the prior, max violation "
        f"{result.pso.maxcv:.3g}; {result.wall_time:.1f} s"
    )
    try:
        emit_result(args, table, doc)
    except OSError as exc:  # the profile is written; only the summary is lost
        print(f"auv-excite design: error: {exc}", file=sys.stderr)
        return 2
    return 0 if result.pso.success else 1
