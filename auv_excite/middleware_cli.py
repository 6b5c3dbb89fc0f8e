"""Command-line front of the middleware: ``auv-excite node player|sim|identify``,
``auv-excite trial`` and ``auv-excite replay``.

For ``cli.py``: ``register_cli(subparsers)`` adds the three sub-commands, each with
``func`` set to a callable taking the parsed namespace and returning the exit code. The
launcher starts the nodes as ``python -m auv_excite.middleware_cli node <name> …``.

Degrees appear only here (``--rate-limit-deg``); everything below is SI and radians.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import threading
from dataclasses import asdict

from .errors import AuvExciteError
from .nodes_impl.common import is_finite_number, parse_assignments, parse_envelope

__all__ = [
    "register_cli",
    "add_node_arguments",
    "run_node",
    "node_main",
    "main",
    "parse_assignments",
]


def _setup_logging(verbose: bool) -> None:
    """Log the ``auv_excite`` loggers to stderr (INFO with ``-v``, else WARNING); other
    libraries' loggers (JAX's backend chatter, say) stay at Python's default, WARNING."""
    logger = logging.getLogger("auv_excite")
    logger.setLevel(logging.INFO if verbose else logging.WARNING)
    if not any(getattr(h, "_auv_excite", False) for h in logger.handlers):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s: %(message)s"))
        handler._auv_excite = True  # one handler however often a node is set up
        logger.addHandler(handler)
        logger.propagate = False


# --------------------------------------------------------------------------------------
# Nodes


def _add_sim_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", choices=["sway", "6dof"], default="sway", help="model kind")
    p.add_argument("--vehicle", default="hydrolab300", help="vehicle name or TOML file")
    p.add_argument("--channels", default=None, help="input channels, comma separated")
    p.add_argument("--dt", type=float, default=0.05, help="step and sample period [s]")
    p.add_argument("--rate-factor", type=float, default=1.0, help="speed (x real time)")
    p.add_argument(
        "--sigma", action="append", default=None, metavar="OUT=STD",
        help="noise standard deviation per output [SI], e.g. v=1e-4,vdot=5e-4",
    )  # fmt: skip
    p.add_argument("--snr", type=float, default=None, help="noise from SNR (needs --profile)")
    p.add_argument("--profile", default=None, help="profile giving the RMS for --snr")
    p.add_argument("--true-params", choices=["nominal", "prior"], default="nominal")
    p.add_argument("--seed", type=int, default=0, help="seed of the parameter draw and noise")
    p.add_argument(
        "--rate-limit-deg", type=float, default=None, help="fin rate limit [deg/s] (none)"
    )
    p.add_argument("--key-vehicle", default=None, help="vehicle name in the keys")
    p.add_argument("--max-ticks", type=int, default=None, help="stop after N steps (tests)")
    p.add_argument(
        "--command-timeout", type=float, default=1.0,
        help="fins neutral and the trial released after this long without a command from "
        "its player [s wall] (default 1.0)",
    )  # fmt: skip


def _add_player_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", required=True, help="profile JSON to play")
    p.add_argument(
        "--trial-id",
        default=None,
        help="trial name, also the log files' stem: letters, digits, . _ - (default: the time)",
    )
    p.add_argument("--rate-factor", type=float, default=1.0, help="speed (x real time)")
    p.add_argument("--require", default="sim", help="nodes to wait for, comma separated")
    p.add_argument("--wait-timeout", type=float, default=60.0, help="wait for nodes [s]")
    p.add_argument("--silence-timeout", type=float, default=1.0, help="abort after [s] silent")
    p.add_argument(
        "--envelope", action="append", default=None, metavar="OUT=LIMIT",
        help="abort if |z - y0| > LIMIT [SI]; 'none' for no envelope; default from the profile",
    )  # fmt: skip
    p.add_argument("--envelope-factor", type=float, default=2.0, help="default envelope margin")
    p.add_argument("--envelope-snr", type=float, default=10.0, help="lowest SNR expected")
    p.add_argument("--lead", type=float, default=0.25, help="start to first command [s]")
    p.add_argument("--key-vehicle", default=None, help="vehicle name in the keys")


def _add_identifier_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--key-vehicle", default="hydrolab300", help="vehicle name in the keys")
    p.add_argument("--trial-id", default=None, help="trial to identify (default: first)")
    p.add_argument("--out", default="logs", help="folder of the .mcap and .rrd files")
    p.add_argument("--no-rrd", action="store_true", help="do not write the .rrd")
    p.add_argument(
        "--rerun-connect", default=None, metavar="URL",
        help="stream to a viewer, e.g. rerun+http://127.0.0.1:9876/proxy",
    )  # fmt: skip
    p.add_argument("--rolling-period", type=float, default=10.0, help="[s] vehicle time; 0=off")
    p.add_argument("--end-grace", type=float, default=3.0, help="wait for last samples [s]")
    p.add_argument("--keep-running", action="store_true", help="do not exit after the trial")
    p.add_argument(
        "--start-timeout", type=float, default=10.0,
        help="a trial seen under way whose start its player does not give back within this "
        "long ends the node with exit 4 [s] (default 10)",
    )  # fmt: skip
    p.add_argument(
        "--disk-reserve-mb", type=float, default=64.0,
        help="stop the .rrd when fewer MiB than this are free, so the MCAP keeps the disk; "
        "0 never stops it (default 64)",
    )  # fmt: skip


def add_node_arguments(parser: argparse.ArgumentParser) -> None:
    """Sub-commands ``player``, ``sim``, ``identify`` of ``auv-excite node``."""
    from .zenoh_config import add_zenoh_arguments

    sub = parser.add_subparsers(dest="node", required=True)
    for name, adder, text in (
        ("player", _add_player_arguments, "play a profile onto the vehicle"),
        ("sim", _add_sim_arguments, "simulated AUV"),
        ("identify", _add_identifier_arguments, "record, re-estimate, review"),
    ):
        p = sub.add_parser(name, help=text, description=text)
        adder(p)
        add_zenoh_arguments(p)
        p.add_argument("-v", "--verbose", action="store_true", help="log progress")


def _sim_config(args):
    from .nodes_impl.sim import SimConfig, noise_sigma_for_profile, true_parameters

    zs = _zenoh(args)
    sigma = parse_assignments(args.sigma, "--sigma")
    channels = tuple(args.channels.split(",")) if args.channels else None
    if args.snr is not None:
        if args.profile is None:
            raise AuvExciteError("--snr needs --profile (the response that sets the RMS)")
        from .models import build_model
        from .nodes_impl.player import plan_from_profile

        plan = plan_from_profile(args.profile)
        model = build_model(args.model, args.vehicle, channels=channels or plan.channels)
        theta = true_parameters(model, args.true_params, args.seed)
        sigma = {**noise_sigma_for_profile(model, plan.u, plan.sample_period, theta, args.snr),
                 **sigma}  # fmt: skip
    if args.rate_limit_deg is not None and not args.rate_limit_deg > 0:  # said in degrees
        raise AuvExciteError(f"--rate-limit-deg must be > 0 [deg/s], got {args.rate_limit_deg!r}")
    rate = None if args.rate_limit_deg is None else math.radians(args.rate_limit_deg)
    return SimConfig(
        model=args.model, vehicle=args.vehicle, channels=channels, dt=args.dt,
        rate_factor=args.rate_factor, sigma=sigma, true_params=args.true_params,
        seed=args.seed, rate_limit=rate, key_vehicle=args.key_vehicle, zenoh=zs,
        max_ticks=args.max_ticks, command_timeout=args.command_timeout,
    )  # fmt: skip


def _player_config(args):
    import time

    from .nodes_impl.player import PlayerConfig, plan_from_profile

    plan = plan_from_profile(args.profile)
    envelope = parse_envelope(args.envelope)
    if envelope is None:
        from .nodes_impl.player import default_envelope

        envelope = default_envelope(plan, factor=args.envelope_factor, snr=args.envelope_snr)
    return PlayerConfig(
        plan=plan,
        trial_id=args.trial_id or time.strftime("trial-%Y%m%dT%H%M%SZ", time.gmtime()),
        rate_factor=args.rate_factor,
        require=tuple(n for n in args.require.split(",") if n),
        wait_timeout=args.wait_timeout,
        silence_timeout=args.silence_timeout,
        envelope=envelope,
        lead=args.lead,
        key_vehicle=args.key_vehicle,
        zenoh=_zenoh(args),
    )


def _identifier_config(args):
    from .nodes_impl.identifier import IdentifierConfig

    return IdentifierConfig(
        key_vehicle=args.key_vehicle, trial_id=args.trial_id, out_dir=args.out,
        rrd=not args.no_rrd, rerun_connect=args.rerun_connect,
        rolling_period=args.rolling_period, end_grace=args.end_grace,
        exit_after_trial=not args.keep_running, start_timeout=args.start_timeout,
        disk_reserve=_mebibytes(args.disk_reserve_mb), zenoh=_zenoh(args),
    )  # fmt: skip


def _mebibytes(mb) -> int:
    if not (is_finite_number(mb) and mb >= 0):
        raise AuvExciteError(f"--disk-reserve-mb must be a finite number >= 0 [MiB], got {mb!r}")
    return int(mb * 2**20)


def _zenoh(args):
    from .zenoh_config import ZenohSettings, free_tcp_ports, settings_from_args

    zs = settings_from_args(args)
    if not zs.listen and not zs.connect and zs.config_file is None:
        # Alone on loopback with no flags: listen on a free port so others can connect.
        zs = ZenohSettings(listen=(f"tcp/127.0.0.1:{free_tcp_ports(1)[0]}",), mode=zs.mode)
    return zs


def run_node(args: argparse.Namespace) -> int:
    """Run the node named by ``args.node``; returns its exit code."""
    from .nodes_impl.common import install_stop_handlers, print_summary

    _setup_logging(getattr(args, "verbose", False))
    stop = threading.Event()
    install_stop_handlers(stop)
    try:
        if args.node == "sim":
            from .nodes_impl.sim import run_sim

            summary = run_sim(_sim_config(args), stop)
        elif args.node == "player":
            from .nodes_impl.player import run_player

            summary = run_player(_player_config(args), stop)
        elif args.node == "identify":
            from .nodes_impl.identifier import run_identifier

            summary = run_identifier(_identifier_config(args), stop)
        else:  # argparse's choices make this unreachable
            raise AuvExciteError(f"unknown node {args.node!r}; choose player, sim or identify")
    except AuvExciteError as exc:
        print(f"auv-excite node {args.node}: {exc}", file=sys.stderr)
        return 2
    print_summary({"node": args.node, **asdict(summary)})
    return int(summary.exit_code)


def node_main(name: str, argv=None) -> int:
    """Entry of ``nodes/<name>.py``: parse ``argv`` for node ``name`` and run it."""
    parser = argparse.ArgumentParser(prog="auv-excite node")
    add_node_arguments(parser)
    args = parser.parse_args([name, *(sys.argv[1:] if argv is None else argv)])
    return run_node(args)


# --------------------------------------------------------------------------------------
# Registration


def register_cli(subparsers) -> None:
    """Add ``node``, ``trial`` and ``replay`` to ``cli.py``'s sub-parsers; each sets
    ``func(args) -> int``."""
    from .cli_logs import add_replay_map_arguments, run_replay_dispatch
    from .replay import add_replay_arguments
    from .trial import add_trial_arguments, run_trial

    p = subparsers.add_parser("node", help="run one node (player, sim, identify) on its own")
    add_node_arguments(p)
    p.set_defaults(func=run_node)
    p = subparsers.add_parser("trial", help="run a trial: player, simulated AUV, identifier")
    add_trial_arguments(p)
    p.set_defaults(func=run_trial)
    p = subparsers.add_parser("replay", help="re-estimate from a trial log")
    add_replay_arguments(p)
    add_replay_map_arguments(p)  # --map MAP.toml: other tools' logs (auv_excite.cli_logs)
    p.set_defaults(func=run_replay_dispatch)


def main(argv=None) -> int:
    """``python -m auv_excite.middleware_cli {node,trial,replay} …``."""
    parser = argparse.ArgumentParser(prog="auv-excite")
    register_cli(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
