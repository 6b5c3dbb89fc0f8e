"""``auv-excite trial``: the command line of :func:`auv_excite.middleware.trial.launch_trial`."""

from __future__ import annotations

import argparse
import sys
import threading
from dataclasses import asdict
from pathlib import Path

from auv_excite.cli.common import (
    add_current_drift_argument,
    add_json_argument,
    add_method_argument,
    add_nuisance_arguments,
    add_quiet_argument,
    add_sea_arguments,
    check_json,
    current_drift_from_args,
    current_from_args,
    emit_result,
    nuisances_from_args,
    process_noise_from_args,
)
from auv_excite.core.errors import AuvExciteError
from auv_excite.middleware.nodes.common import (
    install_stop_handlers,
    parse_assignments,
)
from auv_excite.middleware.trial import TrialOutcome, TrialSpec, launch_trial
from auv_excite.signals.designs import robust_design
from auv_excite.signals.profiles import load_profile


def add_trial_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``auv-excite trial``."""
    parser.add_argument(
        "--profile", default=None, help="profile JSON (default: the shipped robust design)"
    )
    parser.add_argument(
        "--model", choices=["sway", "6dof"], default=None,
        help="the shipped robust design of this model when no --profile (default sway)",
    )  # fmt: skip
    parser.add_argument("--rate-factor", type=float, default=1.0, help="speed (x real time)")
    parser.add_argument(
        "--true-params", choices=["nominal", "prior"], default="nominal",
        help="the simulated vehicle's parameters: nominal, or drawn from the prior",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="seed of true parameters and noise")
    parser.add_argument("--snr", type=float, default=30.0, help="measurement SNR [-]")
    parser.add_argument("--out", default="logs", help="output folder")
    parser.add_argument(
        "--trial-id",
        default=None,
        help="trial name, also the log files' stem: letters, digits, . _ - (default: the time)",
    )
    parser.add_argument("--rolling-period", type=float, default=10.0, help="[s]; 0 = off")
    parser.add_argument(
        "--envelope", action="append", default=[], metavar="OUT=LIMIT",
        help="player envelope override [SI] or 'none'",
    )  # fmt: skip
    parser.add_argument(
        "--silence-timeout", type=float, default=1.0,
        help="abort after this long without a measurement [s]",
    )  # fmt: skip
    parser.add_argument("--rerun-connect", default=None, metavar="URL", help="live viewer")
    parser.add_argument("--no-rrd", action="store_true", help="no .rrd file")
    parser.add_argument(
        "--foxglove", default=None, metavar="[HOST:]PORT",
        help="the identifier serves the trial live to Foxglove (WebSocket; host 127.0.0.1)",
    )  # fmt: skip
    add_sea_arguments(parser)
    add_current_drift_argument(parser)
    add_nuisance_arguments(parser)
    add_method_argument(parser)
    parser.add_argument("--timeout", type=float, default=600.0, help="extra time allowed [s]")
    add_json_argument(parser, "the outcome (exit code, trial id, log files, node summaries)")
    add_quiet_argument(parser)


def _shipped_profile(model: str | None) -> Path:
    """The shipped robust design of ``model`` (sway when not given)."""
    name = "sway" if model is None else model.lower()
    path = robust_design(name)
    if path is None:
        raise AuvExciteError(
            f"no shipped robust profile for model {name!r} (shipped: sway, 6dof); "
            "pass --profile FILE.json"
        )
    return path


def run_trial(args: argparse.Namespace) -> int:
    """Run ``auv-excite trial``; prints where the logs are and the estimate table."""

    stop = threading.Event()
    install_stop_handlers(stop)
    try:
        profile = args.profile or _shipped_profile(args.model)
        check_json(args, {"profile input": profile})
        if args.profile and args.model:  # --model picks a shipped design; it cannot override
            got = load_profile(args.profile).model
            if got != args.model:
                raise AuvExciteError(
                    f"--model {args.model} but {args.profile} is a {got!r} profile; --model "
                    "only picks the shipped design when no --profile is given"
                )
        spec = TrialSpec(
            profile=profile, out_dir=args.out, trial_id=args.trial_id,
            rate_factor=args.rate_factor, true_params=args.true_params, seed=args.seed,
            snr=args.snr, rolling_period=args.rolling_period, envelope=tuple(args.envelope),
            silence_timeout=args.silence_timeout, rerun_connect=args.rerun_connect,
            rrd=not args.no_rrd, timeout=args.timeout, foxglove=args.foxglove,
            process_noise=process_noise_from_args(args),
            sensor_bias=parse_assignments(args.sensor_bias, "--sensor-bias"),
            initial_state=parse_assignments(args.initial_state, "--initial-state"),
            nuisances=nuisances_from_args(args), current=current_from_args(args),
            method=args.method, method_cutoff=args.method_cutoff,
            current_drift=current_drift_from_args(args),
        )  # fmt: skip
        outcome = launch_trial(spec, stop)
    except AuvExciteError as exc:
        print(f"auv-excite trial: {exc}", file=sys.stderr)
        return 2
    return report_outcome(outcome, args)


def format_outcome(outcome: TrialOutcome) -> str:
    """Where the logs are, and the estimate table."""
    lines = [f"trial {outcome.trial_id}: {outcome.message}"]
    if outcome.mcap and Path(outcome.mcap).is_file():
        lines.append(f"  MCAP:  {outcome.mcap}")
    else:
        lines.append(f"  MCAP:  none written (see the node outputs {outcome.trial_id}.*.err)")
    if outcome.rrd:
        lines.append(f"  rerun: {outcome.rrd}   (view with: rerun {outcome.rrd})")
    if outcome.table:
        lines.append(outcome.table)
    return "\n".join(lines)


def report_outcome(outcome: TrialOutcome, args: argparse.Namespace | None = None) -> int:
    """Print :func:`format_outcome` and write the outcome where ``args.json`` says (see
    :func:`auv_excite.cli.common.emit_result`); return the trial's exit code."""
    try:
        emit_result(args or argparse.Namespace(), format_outcome(outcome), asdict(outcome))
    except OSError as exc:  # the logs are written; only the JSON is lost
        print(f"auv-excite trial: {exc}", file=sys.stderr)
        return 1 if outcome.exit_code == 0 else int(outcome.exit_code)
    finally:
        if outcome.exit_code != 0:
            print(f"  node exit codes: {outcome.codes}", file=sys.stderr)
    return int(outcome.exit_code)
