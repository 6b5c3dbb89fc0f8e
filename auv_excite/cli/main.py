"""The ``auv-excite`` command line: thin wrappers over the library.

Degrees appear only here, at the edge (``--amplitude-deg``); everything passed on is SI.
Each sub-command returns an exit code: 0 success, 2 bad input (with a message that says
what was wrong), 1 a run that did not succeed (a trial node failed, a fit did not
converge where that was required).
"""

from __future__ import annotations

import argparse
import math
import sys

from auv_excite import __version__
from auv_excite.cli.common import (
    ArgumentParser,
    add_current_argument,
    add_json_argument,
    add_nuisance_arguments,
    add_quiet_argument,
    check_json,
    current_from_args,
    emit_result,
    nuisances_from_args,
    parse_args,
    setup_logging,
)
from auv_excite.cli.design import add_design_arguments, run_design_cli
from auv_excite.cli.estimate import add_estimate_arguments
from auv_excite.cli.evaluation import add_evaluate_arguments, run_evaluate_cli
from auv_excite.cli.logs import (
    add_crlb_map_arguments,
    add_log_arguments,
    run_crlb_with_map,
    run_estimate,
)
from auv_excite.cli.middleware import register_cli
from auv_excite.cli.reproduce import add_reproduce_arguments, run_reproduce_cli
from auv_excite.cli.run import run_quickstart
from auv_excite.cli.zenoh import add_router_arguments, run_router
from auv_excite.core.errors import AuvExciteError
from auv_excite.core.files import check_not_input, check_output_path
from auv_excite.design.information import analyse
from auv_excite.models import build_model
from auv_excite.models.noise import NoiseModel
from auv_excite.models.vehicle import vehicle_file
from auv_excite.signals import time_grid
from auv_excite.signals.profiles import input_files, load_profile, profile_from_input, save_profile
from auv_excite.signals.standard import SIGNAL_KINDS, standard_input

try:  # the [completion] extra
    import shtab
except ImportError:  # pragma: no cover - without the extra
    shtab = None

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

    if args.map:
        given = [f for f, v in (("--current", args.current), ("--bias", args.bias),
                                ("--initial", args.initial),
                                ("--current-estimate", args.current_estimate)) if v]  # fmt: skip
        if given:
            raise AuvExciteError(
                f"crlb --map plans a sensor suite's rates; it does not take {', '.join(given)} "
                "(give those without --map)"
            )
        return run_crlb_with_map(args)
    profile = load_profile(args.profile)
    check_json(args, input_files(args.profile, profile.vehicle))
    model = profile.build_model()
    noise = NoiseModel(snr=args.snr, snr_unit=args.snr_unit)
    result = analyse(model, profile.u, profile.sample_period, noise=noise,
                     nuisances=nuisances_from_args(args),
                     current=current_from_args(args))  # fmt: skip
    snr = f"SNR {args.snr:g}" + (" dB" if args.snr_unit == "db" else " (amplitude ratio)")
    table = _crlb_table(result, f"{profile.name}: {model.describe()}, {snr}")
    # strict JSON: to_dict writes a bound that does not exist (e.g. U = 0) as null
    emit_result(args, table, result.to_dict(), strict=True)
    return 0


def _cmd_signal(args) -> int:

    check_output_path(args.out, "--out profile")  # before the input is built
    check_not_input(args.out, {"--vehicle file": vehicle_file(args.vehicle)}, "--out profile")
    check_json(args, {"--vehicle file": vehicle_file(args.vehicle), "--out profile": args.out})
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
    doc = {
        "profile": str(path),
        "kind": args.kind,
        "model": model.kind,
        "samples": len(t),
        "sample_period_s": args.dt,
        "channels": list(model.input_names),
        "amplitude_rad": amplitude,
        "seed": args.seed,
    }
    text = (
        f"wrote {path} ({args.kind}, {model.kind}, {len(t)} samples, channels {model.input_names})"
    )
    emit_result(args, text, doc)
    return 0


def _cmd_run(args) -> int:

    return run_quickstart(args)


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="auv-excite",
        description="Robust input design and identification of AUV hydrodynamics "
        "(Nouri & Valadi 2017).",
    )
    parser.add_argument(
        "--version", action="version", version=f"auv-excite {__version__}",
        help="print the installed version and exit",
    )  # fmt: skip
    _add_completion(parser)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("run", help="the main job on embedded defaults (quick start)")
    p.add_argument("--out", default="logs", help="folder for trial logs")
    p.add_argument("--rate-factor", type=float, default=4.0, help="trial speed-up [-]")
    p.add_argument("--seed", type=int, default=1, help="seed of the hidden true parameters")
    p.add_argument("--no-trial", action="store_true", help="only the CRLB comparison")
    add_quiet_argument(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("crlb", help="Cramér–Rao bounds of a profile")
    p.add_argument("profile", help="profile JSON (auv-excite.profile/1)")
    p.add_argument("--snr", type=float, default=30.0, help="signal-to-noise ratio [-]")
    p.add_argument(
        "--snr-unit", choices=("amplitude", "db"), default="amplitude", help="unit of --snr"
    )
    add_json_argument(p, "the bounds (one that does not exist, e.g. at U = 0, is null)")
    add_quiet_argument(p)
    add_nuisance_arguments(p)  # the bound with these estimated too (marginalised)
    add_current_argument(p)  # the sea's current the bound is evaluated in
    add_crlb_map_arguments(p)  # --map MAP.toml: a planned sensor suite (auv_excite.cli.logs)
    p.set_defaults(func=_cmd_crlb)

    p = sub.add_parser("signal", help="write a profile of a standard input")
    p.add_argument("kind", choices=SIGNAL_KINDS, help="the standard input")
    p.add_argument("--model", choices=("sway", "6dof"), required=True, help="model kind")
    p.add_argument("--out", required=True, help="profile JSON to write")
    p.add_argument("--vehicle", default="hydrolab300", help="shipped name or TOML path")
    p.add_argument(
        "--channels", default=None,
        help="input channels, comma-separated, e.g. add X_prop; default: the model's fins",
    )  # fmt: skip
    p.add_argument(
        "--duration", type=float, default=60.0, help="length [s]; at most 10^7 samples of --dt"
    )
    p.add_argument("--dt", type=float, default=0.05, help="sample period [s]")
    p.add_argument("--amplitude-deg", type=float, default=10.0, help="fin amplitude [deg]")
    p.add_argument("--seed", type=int, default=0, help="seed of the random kinds")
    add_json_argument(p, "what was written (path, kind, samples, channels)")
    add_quiet_argument(p)
    p.set_defaults(func=_cmd_signal)

    _register_optional(sub)
    return parser


def _add_completion(parser: argparse.ArgumentParser) -> None:
    """``--print-completion bash|zsh|tcsh`` from shtab (the ``[completion]`` extra)."""
    if shtab is not None:
        shtab.add_argument_to(parser, "--print-completion", help="print a shell completion script")
        return

    def missing(_value: str) -> str:
        raise argparse.ArgumentTypeError("needs shtab: pip install 'auv-excite[completion]'")

    parser.add_argument(
        "--print-completion", type=missing, metavar="{bash,zsh,tcsh}",
        help="print a shell completion script (needs the [completion] extra)",
    )  # fmt: skip


def _register_optional(sub) -> None:
    """Sub-commands implemented next to their modules (design, evaluation, middleware,
    reproduction)."""

    p = sub.add_parser("design", help="robust APRBS design by constraint-robust PSO")
    add_design_arguments(p)
    p.set_defaults(func=run_design_cli)
    p = sub.add_parser("evaluate", help="Monte Carlo evaluation of a profile")
    add_evaluate_arguments(p)
    p.set_defaults(func=run_evaluate_cli)
    p = sub.add_parser("estimate", help="output-error fit of one data set")
    add_estimate_arguments(p)
    add_log_arguments(p)  # --log LOG --map MAP.toml (auv_excite.cli.logs)
    p.set_defaults(func=run_estimate)
    register_cli(sub)

    p = sub.add_parser("reproduce", help="reproduce the paper's tables and figures")
    add_reproduce_arguments(p)
    p.set_defaults(func=run_reproduce_cli)
    p = sub.add_parser("router", help="a Zenoh router from a JSON5 file (lab networks, ACL)")
    add_router_arguments(p)
    p.set_defaults(func=run_router)


def main(argv=None) -> int:
    parser = build_parser()
    args = parse_args(parser, argv)
    setup_logging(getattr(args, "verbose", False))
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
