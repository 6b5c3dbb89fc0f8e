"""The ``auv-excite`` command line: thin wrappers over the library.

Degrees appear only here, at the edge (``--amplitude-deg``); everything passed on is SI.
Each sub-command returns an exit code: 0 success, 2 bad input (with a message that says
what was wrong), 1 a run that did not succeed (a trial node failed, a fit did not
converge where that was required).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from . import __version__
from .errors import AuvExciteError

__all__ = ["main", "build_parser"]


def _crlb_table(result, title: str = "") -> str:
    lines = [title] if title else []
    lines.append(f"{'parameter':<10} {'nominal':>12} {'CRLB std':>12} {'rel. CRLB %':>12}")
    for name, nom, std, rel in zip(
        result.parameter_names, result.theta, result.crlb_std, result.relative_crlb_percent
    ):
        lines.append(f"{name:<10} {nom:>12.5g} {std:>12.4g} {rel:>12.4g}")
    crit = result.criteria
    lines.append(
        "criteria (relative scaling): "
        f"tr = {crit['trace']:.4g}, lambda_max = {crit['maxeig']:.4g}, "
        f"log det = {crit['det']:.4g}"
    )
    return "\n".join(lines)


def _cmd_crlb(args) -> int:
    from .cli_logs import run_crlb_with_map
    from .information import analyse
    from .noise import NoiseModel
    from .profiles import load_profile

    if args.map:
        return run_crlb_with_map(args)
    profile = load_profile(args.profile)
    model = profile.build_model()
    noise = NoiseModel(snr=args.snr, snr_unit=args.snr_unit)
    result = analyse(model, profile.u, profile.sample_period, noise=noise)
    if args.json:
        # strict JSON: to_dict writes a bound that does not exist (e.g. U = 0) as null
        print(json.dumps(result.to_dict(), indent=1, allow_nan=False))
    else:
        snr = f"SNR {args.snr:g}" + (" dB" if args.snr_unit == "db" else " (amplitude ratio)")
        print(_crlb_table(result, f"{profile.name}: {model.describe()}, {snr}"))
    return 0


def _cmd_signal(args) -> int:
    from .files import check_not_input, check_output_path
    from .models import build_model
    from .profiles import profile_from_input, save_profile
    from .signals import time_grid
    from .signals.standard import standard_input
    from .vehicle import vehicle_file

    check_output_path(args.out, "--out profile")  # before the input is built
    check_not_input(args.out, {"--vehicle file": vehicle_file(args.vehicle)}, "--out profile")
    channels = args.channels.split(",") if args.channels else None
    model = build_model(args.model, args.vehicle, channels=channels)
    t = time_grid(args.duration, args.dt)
    amplitude = math.radians(args.amplitude_deg)
    u = standard_input(args.kind, model, t, amplitude=amplitude, rng=args.seed)
    design = {
        "kind": args.kind,
        "amplitude_rad": amplitude,
        "seed": args.seed,
        "duration_s": args.duration,
        "generator": "auv_excite.signals.standard.standard_input",
    }
    profile = profile_from_input(model, u, args.dt, name=f"{args.model}-{args.kind}", design=design)
    path = save_profile(profile, args.out)
    print(
        f"wrote {path} ({args.kind}, {model.kind}, {len(t)} samples, channels {model.input_names})"
    )
    return 0


def _cmd_run(args) -> int:
    from .quickstart import run_quickstart

    return run_quickstart(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="auv-excite",
        description="Robust input design and identification of AUV hydrodynamics "
        "(Nouri & Valadi 2017).",
    )
    parser.add_argument(
        "--version", action="version", version=f"auv-excite {__version__}",
        help="print the installed version and exit",
    )  # fmt: skip
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("run", help="the main job on embedded defaults (quick start)")
    p.add_argument("--out", default="logs", help="folder for trial logs [default logs/]")
    p.add_argument("--rate-factor", type=float, default=4.0, help="trial speed-up [-]")
    p.add_argument("--seed", type=int, default=1, help="seed of the hidden true parameters")
    p.add_argument("--no-trial", action="store_true", help="only the CRLB comparison")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("crlb", help="Cramér–Rao bounds of a profile")
    p.add_argument("profile", help="profile JSON (auv-excite.profile/1)")
    p.add_argument("--snr", type=float, default=30.0, help="signal-to-noise ratio [-]")
    p.add_argument("--snr-unit", choices=("amplitude", "db"), default="amplitude")
    p.add_argument(
        "--json",
        action="store_true",
        help="print JSON instead of a table; a non-finite number (NaN, inf: a bound that "
        "does not exist, e.g. at U = 0) is written as null",
    )
    from .cli_logs import add_crlb_map_arguments

    add_crlb_map_arguments(p)  # --map MAP.toml: a planned sensor suite (auv_excite.cli_logs)
    p.set_defaults(func=_cmd_crlb)

    from .signals.standard import SIGNAL_KINDS

    p = sub.add_parser("signal", help="write a profile of a standard input")
    p.add_argument("kind", choices=SIGNAL_KINDS)
    p.add_argument("--model", choices=("sway", "6dof"), required=True)
    p.add_argument("--out", required=True, help="profile JSON to write")
    p.add_argument("--vehicle", default="hydrolab300", help="shipped name or TOML path")
    p.add_argument("--channels", default=None, help="comma-separated, e.g. add X_prop")
    p.add_argument(
        "--duration", type=float, default=60.0, help="length [s]; at most 10^7 samples of --dt"
    )
    p.add_argument("--dt", type=float, default=0.05, help="sample period [s]")
    p.add_argument("--amplitude-deg", type=float, default=10.0, help="fin amplitude [deg]")
    p.add_argument("--seed", type=int, default=0, help="seed of the random kinds [default 0]")
    p.set_defaults(func=_cmd_signal)

    _register_optional(sub)
    return parser


def _register_optional(sub) -> None:
    """Sub-commands implemented next to their modules (design, evaluation, middleware,
    reproduction)."""
    from .cli_logs import add_log_arguments, run_estimate
    from .design_cli import add_design_arguments, run_design_cli
    from .estimation import add_estimate_arguments
    from .evaluation_cli import add_evaluate_arguments, run_evaluate_cli
    from .middleware_cli import register_cli

    p = sub.add_parser("design", help="robust APRBS design by constraint-robust PSO")
    add_design_arguments(p)
    p.set_defaults(func=run_design_cli)
    p = sub.add_parser("evaluate", help="Monte Carlo evaluation of a profile")
    add_evaluate_arguments(p)
    p.set_defaults(func=run_evaluate_cli)
    p = sub.add_parser("estimate", help="output-error fit of one data set")
    add_estimate_arguments(p)
    add_log_arguments(p)  # --log LOG --map MAP.toml (auv_excite.cli_logs)
    p.set_defaults(func=run_estimate)
    register_cli(sub)
    from .reproduce import add_reproduce_arguments, run_reproduce_cli

    p = sub.add_parser("reproduce", help="reproduce the paper's tables and figures")
    add_reproduce_arguments(p)
    p.set_defaults(func=run_reproduce_cli)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (AuvExciteError, OSError) as exc:  # bad input, or a file the user must fix
        print(f"auv-excite {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"auv-excite {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
