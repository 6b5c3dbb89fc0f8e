"""``auv-excite evaluate``: the command line of :mod:`auv_excite.identification.evaluation`.

``auv-excite evaluate PROFILE --runs N [--uncertainty F] [--snr S] ...`` runs the Monte Carlo
protocol of MODEL.md §8 on a profile and prints
:func:`~auv_excite.identification.evaluation.format_result`'s table (and the result as
JSON with ``--json``); the campaign itself is the library's.
"""

from __future__ import annotations

import sys

from auv_excite.cli.common import (
    add_current_drift_argument,
    add_json_argument,
    add_method_argument,
    add_nuisance_arguments,
    add_quiet_argument,
    add_scheduler_argument,
    add_sea_arguments,
    check_json,
    current_drift_from_args,
    current_from_args,
    dask_cluster,
    emit_result,
    nuisances_from_args,
    process_noise_from_args,
    show_progress,
)
from auv_excite.identification.evaluation import (
    _STARTS,
    CampaignInterrupted,
    EvaluationError,
    Experiment,
    MonteCarloConfig,
    format_result,
    monte_carlo,
)
from auv_excite.middleware.nodes.common import parse_assignments
from auv_excite.models.process_noise import ProcessNoise
from auv_excite.signals.profiles import input_files, load_profile

__all__ = ["add_evaluate_arguments", "run_evaluate_cli"]


def add_evaluate_arguments(parser) -> None:
    """Add the arguments of ``auv-excite evaluate PROFILE --runs N ...`` to ``parser``."""
    parser.add_argument("profile", help="profile JSON (model, vehicle, inputs, time grid)")
    parser.add_argument("--runs", type=int, required=True, help="number of Monte Carlo runs")
    parser.add_argument(
        "--uncertainty",
        type=float,
        default=0.25,
        help="draw the true parameters from nominal +/- this fraction of |nominal| "
        "(0.25 is Table 3 and the paper's prior; 0 runs at nominal, Table 2)",
    )
    parser.add_argument("--snr", type=float, default=30.0, help="signal-to-noise ratio [-]")
    parser.add_argument(
        "--snr-db", action="store_true", help="--snr is in dB (20 log10 of the amplitude ratio)"
    )
    parser.add_argument("--seed", type=int, default=0, help="base seed")
    parser.add_argument(
        "--start",
        choices=_STARTS,
        default="nominal",
        help="estimator start: nominal, the true values, or random in the box the truth is "
        "drawn from (the vehicle's prior box at --uncertainty 0)",
    )
    parser.add_argument(
        "--estimate-noise", action="store_true", help="estimate sigma from the residuals"
    )
    add_sea_arguments(parser)
    add_current_drift_argument(parser)
    add_method_argument(parser, cutoff=False)
    add_nuisance_arguments(parser)
    parser.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    add_scheduler_argument(parser, "the campaign's runs")
    add_json_argument(parser, "the campaign's result")
    parser.add_argument(
        "--include-runs", action="store_true", help="add every run's record to the JSON"
    )
    add_quiet_argument(parser, progress_alias="--no-progress")


def _process_settings(args) -> dict:
    """The configuration's ``process_noise`` and ``method`` (none when both are default,
    so the default campaign is configured as before)."""
    process = process_noise_from_args(args)
    out = {} if process is None else {"process_noise": process}
    if args.method != "output-error":  # the filter assumes the simulated forces' corner
        out["method"] = args.method
        out["process_noise"] = process or ProcessNoise(cutoff=args.process_cutoff)
    return out


def run_evaluate_cli(args) -> int:
    """Run ``auv-excite evaluate``; returns 0 on success, 2 on bad input, 130 when
    interrupted (after reporting the runs that finished)."""
    try:
        config = MonteCarloConfig(
            runs=args.runs,
            uncertainty=args.uncertainty,
            snr=args.snr,
            snr_unit="db" if args.snr_db else "amplitude",
            seed=args.seed,
            start=args.start,
            estimate_noise=args.estimate_noise,
            **_process_settings(args),
            sensor_bias=parse_assignments(args.sensor_bias, "--sensor-bias") or None,
            initial_state=parse_assignments(args.initial_state, "--initial-state") or None,
            nuisances=nuisances_from_args(args),
            current=current_from_args(args),
            current_drift=current_drift_from_args(args),
        )
        if args.workers is not None and args.workers < 1:
            raise EvaluationError(f"--workers: expected a positive integer, got {args.workers}")
        profile = load_profile(args.profile)
        check_json(args, input_files(args.profile, profile.vehicle))  # before the campaign
        experiment = Experiment.from_profile(profile)
        status = 0
        with dask_cluster(args.scheduler, EvaluationError) as (executor, _threads):
            try:
                on = {} if executor is None else {"executor": executor}  # a cluster's
                result = monte_carlo(
                    experiment, config, workers=args.workers, progress=show_progress(args), **on
                )
            except CampaignInterrupted as stop:  # Ctrl-C: the finished runs are reported
                result, status = stop.partial, 130
                print(f"auv-excite evaluate: {stop}; reporting those", file=sys.stderr)
    except (ValueError, OSError) as exc:
        print(f"auv-excite evaluate: {exc}", file=sys.stderr)
        return 2
    # with the JSON on stdout the table goes to stderr, so that stdout parses
    emit_result(args, format_result(result), result.to_dict(include_runs=args.include_runs))
    return status
