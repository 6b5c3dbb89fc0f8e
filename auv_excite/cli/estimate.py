"""``auv-excite estimate PROFILE MEASUREMENT``: the command line of
:func:`auv_excite.identification.estimation.estimate`."""

from __future__ import annotations

import sys

import numpy as np

from auv_excite.cli.common import (
    add_json_argument,
    add_method_argument,
    add_nuisance_arguments,
    add_quiet_argument,
    add_sea_arguments,
    check_json,
    current_from_args,
    emit_result,
    nuisances_from_args,
    process_noise_from_args,
)
from auv_excite.identification.estimation import (
    MEASUREMENT_FORMAT,
    EstimationError,
    EstimationResult,
    estimate,
    load_measurement,
)
from auv_excite.middleware.nodes.common import parse_assignments
from auv_excite.models.noise import NoiseModel, add_noise, as_generator
from auv_excite.models.process_noise import force_sequence, simulate_forced
from auv_excite.models.simulation import simulate
from auv_excite.signals.profiles import input_files, load_profile


def add_estimate_arguments(parser) -> None:
    """Add the arguments of ``auv-excite estimate PROFILE MEASUREMENT`` to ``parser``."""
    parser.add_argument(
        "profile", nargs="?", help="profile JSON (model, vehicle, inputs, grid); not with --log"
    )
    parser.add_argument(
        "measurement",
        nargs="?",
        help="measured outputs, CSV with a header (t and the model's output names) or "
        f"JSON ({MEASUREMENT_FORMAT}); omit with --synthetic",
    )
    parser.add_argument(
        "--synthetic",
        type=int,
        metavar="SEED",
        help="instead of a file, simulate the measurement at nominal with noise (this seed)",
    )
    parser.add_argument("--snr", type=float, default=30.0, help="SNR of --synthetic [-]")
    parser.add_argument(
        "--sigma",
        type=float,
        nargs="+",
        metavar="S",
        help="noise std per output channel [output units]; default: estimated from residuals",
    )
    parser.add_argument(
        "--start",
        type=float,
        nargs="+",
        metavar="THETA",
        help="start values of the identified parameters [SI]; default nominal",
    )
    add_method_argument(parser)
    add_nuisance_arguments(parser)
    add_sea_arguments(parser)  # what --synthetic simulates
    add_json_argument(parser, "the estimate")
    add_quiet_argument(parser)


def _format_estimate(res: EstimationResult, nominal) -> str:
    lines = [
        f"{'parameter':<10} {'nominal':>12} {'estimate':>12} {'crlb std':>11} {'RU %':>8}",
    ]
    for n, th0, th, c, ru in zip(
        res.parameter_names,
        nominal,
        res.theta,
        res.crlb_std,
        res.relative_crlb_percent,
        strict=True,
    ):
        lines.append(f"{n:<10} {th0:>12.5g} {th:>12.5g} {c:>11.4g} {ru:>8.3f}")
    for n, v, c in zip(res.nuisance_names, res.nuisances, res.nuisance_crlb_std, strict=True):
        lines.append(f"{n:<10} {'':>12} {v:>12.5g} {c:>11.4g} {'':>8}")
    if res.method != "output-error":
        lines.append(f"({res.method}: process_variance_Y_w is the variance of the sway "
                     f"force [N^2], corner {res.process_cutoff:g} rad/s)")  # fmt: skip
    lines.append("")
    lines.append(f"{'output':<10} {'sigma':>12} {'residual rms':>13}")
    for n, s, r in zip(res.output_names, res.sigma, res.residual_rms, strict=True):
        lines.append(f"{n:<10} {s:>12.4g} {r:>13.4g}")
    state = "converged" if res.converged else "NOT converged"
    lines.append("")
    lines.append(
        f"{state}: {res.message} (cost {res.cost:.6g}, {res.nfev} evaluations, "
        f"{res.njev} iterations{', sigma estimated' if res.noise_estimated else ''})"
    )
    return "\n".join(lines)


def run_estimate_cli(args) -> int:
    """Run ``auv-excite estimate``; returns 0 if the fit converged, 1 if not, 2 on bad input."""

    try:
        profile = load_profile(args.profile)
        inputs = {
            **input_files(args.profile, profile.vehicle),
            "measurement input": args.measurement,
        }
        check_json(args, inputs)  # before the fit, not after it
        model = profile.build_model()
        u, dt = np.asarray(profile.u, dtype=float), float(profile.sample_period)
        if (args.measurement is None) == (args.synthetic is None):
            raise EstimationError("give either a MEASUREMENT file or --synthetic SEED, not both")
        process = process_noise_from_args(args)  # random forces on the --synthetic vehicle
        if process is not None and args.synthetic is None:
            raise EstimationError("--process-noise shapes --synthetic data only")
        sea_bias = parse_assignments(args.sensor_bias, "--sensor-bias")
        sea_start = parse_assignments(args.initial_state, "--initial-state")
        sea_current = current_from_args(args)
        if (sea_bias or sea_start or sea_current) and args.synthetic is None:
            raise EstimationError(
                "--sensor-bias, --initial-state and --current shape --synthetic data only"
            )
        if args.synthetic is not None:
            x0 = np.asarray(model.x0, dtype=float).copy()
            for name, value in sea_start.items():
                if name not in model.state_names:
                    raise EstimationError(
                        f"--initial-state {name}: the {model.kind} model's states are "
                        f"{list(model.state_names)}"
                    )
                x0[model.state_names.index(name)] = value
            bad = [o for o in sea_bias if o not in model.output_names]
            if bad:
                raise EstimationError(
                    f"--sensor-bias {bad}: the {model.kind} model's outputs are "
                    f"{list(model.output_names)}"
                )
            y = simulate(model, u, dt, x0=x0, current=sea_current).y
            # the sensors' noise of the calm trial, as the sim node and evaluate set it
            sigma_true = NoiseModel(snr=args.snr).sigma(simulate(model, u, dt).y)
            bias = np.array([sea_bias.get(o, 0.0) for o in model.output_names])
            if process is None:
                z = add_noise(y, sigma_true, args.synthetic) + bias
            else:  # the forces, then the measurement noise, from the one seed
                rng = as_generator(args.synthetic, "--synthetic")
                q = process.force_std(model, dt, model.theta_nominal, sigma_true, len(u))
                w = force_sequence(model, len(u), dt, q, process.cutoff, rng)
                y = simulate_forced(model, u, dt, w, x0=x0, current=sea_current).y
                z = add_noise(y, sigma_true, rng) + bias
        else:
            t, z = load_measurement(args.measurement, model.output_names)
            if t is not None:
                tp = np.asarray(profile.t, dtype=float)
                if t.shape != tp.shape or np.max(np.abs(t - tp)) > 1e-6 * max(dt, 1.0):
                    raise EstimationError(
                        f"{args.measurement}: its time column does not match the profile's "
                        f"grid ({tp.size} samples, dt = {dt} s)"
                    )
        cutoff = args.process_cutoff if args.method_cutoff is None else args.method_cutoff
        res = estimate(model, u, z, dt, theta0=args.start, sigma=args.sigma,
                       nuisances=nuisances_from_args(args), method=args.method,
                       process_cutoff=cutoff)  # fmt: skip
    except (ValueError, OSError) as exc:
        print(f"auv-excite estimate: {exc}", file=sys.stderr)
        return 2
    # with the JSON on stdout the table goes to stderr, so that stdout parses
    emit_result(args, _format_estimate(res, model.theta_nominal), res.to_dict())
    return 0 if res.converged else 1
