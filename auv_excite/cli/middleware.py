"""Command-line front of the middleware: ``auv-excite node player|sim|identify|ros2-bridge``,
``auv-excite trial`` and ``auv-excite replay``.

For ``cli.py``: ``register_cli(subparsers)`` adds the three sub-commands, each with
``func`` set to a callable taking the parsed namespace and returning the exit code. The
launcher starts the nodes as ``python -m auv_excite.cli.middleware node <name> …``.

Degrees appear only here (``--rate-limit-deg``); everything below is SI and radians.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from dataclasses import asdict
from pathlib import Path

from auv_excite.cli.common import (
    ArgumentParser,
    add_current_drift_argument,
    add_method_argument,
    add_nuisance_arguments,
    add_sea_arguments,
    current_drift_from_args,
    current_from_args,
    nuisances_from_args,
    parse_args,
    process_noise_from_args,
    setup_logging,
)
from auv_excite.cli.logs import add_replay_map_arguments, run_replay_dispatch
from auv_excite.cli.replay import add_replay_arguments
from auv_excite.cli.trial import add_trial_arguments, run_trial
from auv_excite.cli.zenoh import add_zenoh_arguments, settings_from_args
from auv_excite.core.errors import AuvExciteError
from auv_excite.ingest.mapping import load_map
from auv_excite.middleware.nodes.common import (
    STOP_STACKS_AFTER,
    install_stop_handlers,
    is_finite_number,
    parse_assignments,
    parse_envelope,
    print_summary,
)
from auv_excite.middleware.nodes.identifier import IdentifierConfig, run_identifier
from auv_excite.middleware.nodes.player import (
    PlayerConfig,
    default_envelope,
    plan_from_profile,
    run_player,
)
from auv_excite.middleware.nodes.ros2_bridge import BridgeConfig, run_bridge
from auv_excite.middleware.nodes.sim import (
    SimConfig,
    noise_sigma_for_profile,
    run_sim,
    true_parameters,
)
from auv_excite.middleware.ros2 import LAYOUTS
from auv_excite.middleware.zenoh_config import ZenohSettings, free_tcp_ports
from auv_excite.models import build_model
from auv_excite.models.process_noise import ProcessNoise

__all__ = [
    "register_cli",
    "add_node_arguments",
    "run_node",
    "node_main",
    "main",
    "parse_assignments",
]


# --------------------------------------------------------------------------------------
# Nodes


def _add_sim_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", choices=["sway", "6dof"], default="sway", help="model kind")
    p.add_argument("--vehicle", default="hydrolab300", help="vehicle name or TOML file")
    p.add_argument(
        "--channels", default=None,
        help="input channels, comma separated; default: the model's (or --profile's)",
    )  # fmt: skip
    p.add_argument("--dt", type=float, default=0.05, help="step and sample period [s]")
    p.add_argument("--rate-factor", type=float, default=1.0, help="speed (x real time)")
    p.add_argument(
        "--sigma", action="append", default=None, metavar="OUT=STD",
        help="noise standard deviation per output [SI], e.g. v=1e-4,vdot=5e-4",
    )  # fmt: skip
    p.add_argument("--snr", type=float, default=None, help="noise from SNR (needs --profile)")
    p.add_argument("--profile", default=None, help="profile giving the RMS for --snr")
    p.add_argument(
        "--true-params", choices=["nominal", "prior"], default="nominal",
        help="the simulated vehicle's parameters: nominal, or drawn from the prior",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the parameter draw and noise")
    p.add_argument("--rate-limit-deg", type=float, default=None, help="fin rate limit [deg/s]")
    p.add_argument(
        "--key-vehicle", default=None, help="vehicle name in the keys; default: the vehicle's"
    )
    add_sea_arguments(p)
    add_current_drift_argument(p)
    p.add_argument("--max-ticks", type=int, default=None, help="stop after N steps (tests)")
    p.add_argument(
        "--command-timeout", type=float, default=1.0,
        help="fins neutral and the trial released after this long without a command from "
        "its player [s wall]",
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
    p.add_argument(
        "--envelope-factor",
        type=float,
        default=2.0,
        help="margin of the envelope made from the profile",
    )
    p.add_argument("--envelope-snr", type=float, default=10.0, help="lowest SNR expected")
    p.add_argument("--lead", type=float, default=0.25, help="start to first command [s]")
    p.add_argument(
        "--key-vehicle", default=None,
        help="vehicle name in the keys; default: the profile's vehicle",
    )  # fmt: skip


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
    p.add_argument("--end-grace", type=float, default=10.0, help="wait for a late sample [s]")
    p.add_argument("--keep-running", action="store_true", help="do not exit after the trial")
    p.add_argument(
        "--start-timeout", type=float, default=10.0,
        help="a trial seen under way whose start its player does not give back within this "
        "long ends the node with exit 4 [s]",
    )  # fmt: skip
    add_nuisance_arguments(p)
    add_method_argument(p)
    p.add_argument(
        "--foxglove", default=None, metavar="[HOST:]PORT",
        help="also serve every recorded message live on a Foxglove WebSocket server "
        "(host 127.0.0.1 unless given; needs the foxglove extra)",
    )  # fmt: skip
    p.add_argument(
        "--disk-reserve-mb", type=float, default=64.0,
        help="stop the .rrd when fewer MiB than this are free, so the MCAP keeps the disk; "
        "0 never stops it",
    )  # fmt: skip


def _add_bridge_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--map", required=True, help="mapping file (TOML) of the ROS topics")
    p.add_argument(
        "--topic-type", action="append", default=None, metavar="TOPIC=TYPE",
        help="message type of a mapped topic, e.g. /dvl/twist=geometry_msgs/msg/TwistStamped "
        "(one per topic)",
    )  # fmt: skip
    p.add_argument(
        "--command-topic", action="append", default=None, metavar="CHANNEL=TOPIC",
        help="send this input's commands to TOPIC and read its [inputs.*] topic as its fin "
        "feedback; default: commands on the [inputs.*] topic",
    )  # fmt: skip
    p.add_argument(
        "--clock-topic", default=None, metavar="TOPIC",
        help="a meas on each message of this sensor topic, the one the vehicle publishes last "
        "in each sample; default: the only sensor topic",
    )  # fmt: skip
    p.add_argument(
        "--msg-def", action="append", default=None, metavar="TYPE=FILE.msg",
        help="the .msg definition of a vehicle's own type, e.g. "
        "auv_msgs/msg/FinState=FinState.msg",
    )  # fmt: skip
    p.add_argument(
        "--layout",
        choices=list(LAYOUTS),
        default="rmw_zenoh",
        help="key layout: rmw_zenoh's, or zenoh-bridge-ros2dds's plain topic keys",
    )
    p.add_argument("--domain", type=int, default=0, help="ROS domain id (ROS_DOMAIN_ID)")
    p.add_argument("--ros-node-name", default="auv_excite_bridge", help="ROS node name shown")
    p.add_argument(
        "--dt",
        type=float,
        default=None,
        help="sample period of the meas stream [s]; default: the trial's",
    )
    p.add_argument(
        "--command-timeout", type=float, default=1.0,
        help="neutral command and the trial released after this long without a command [s]",
    )  # fmt: skip
    p.add_argument(
        "--key-vehicle", default=None, help="vehicle name in the keys; default: the map's"
    )


def _pairs(items, what: str) -> dict[str, str]:
    out = {}
    for item in items or ():
        name, sep, value = str(item).partition("=")
        if not sep or not name.strip() or not value.strip():
            raise AuvExciteError(f"{what} {item!r} is not NAME=VALUE")
        out[name.strip()] = value.strip()
    return out


def _definitions(items) -> dict[str, str]:
    out = {}
    for name, path in _pairs(items, "--msg-def").items():
        try:
            out[name] = Path(path).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise AuvExciteError(f"--msg-def {name}={path}: cannot read it ({exc})") from None
    return out


def _bridge_config(args):
    return BridgeConfig(
        log_map=load_map(args.map), topic_types=_pairs(args.topic_type, "--topic-type"),
        command_topics=_pairs(args.command_topic, "--command-topic"),
        definitions=_definitions(args.msg_def), clock_topic=args.clock_topic,
        layout=args.layout,
        domain=args.domain, node_name=args.ros_node_name, dt=args.dt,
        command_timeout=args.command_timeout, key_vehicle=args.key_vehicle, zenoh=_zenoh(args),
    )  # fmt: skip


def add_node_arguments(parser: argparse.ArgumentParser) -> None:
    """Sub-commands ``player``, ``sim``, ``identify``, ``ros2-bridge`` of ``auv-excite node``."""

    sub = parser.add_subparsers(dest="node", required=True)
    for name, adder, text in (
        ("player", _add_player_arguments, "play a profile onto the vehicle"),
        ("sim", _add_sim_arguments, "simulated AUV"),
        ("identify", _add_identifier_arguments, "record, re-estimate, review"),
        ("ros2-bridge", _add_bridge_arguments, "a ROS 2 vehicle on rmw_zenoh keys as the vehicle"),
    ):
        p = sub.add_parser(name, help=text, description=text)
        adder(p)
        add_zenoh_arguments(p)
        p.add_argument("-v", "--verbose", action="store_true", help="log progress")


def _sim_config(args):

    zs = _zenoh(args)
    sigma = parse_assignments(args.sigma, "--sigma")
    channels = tuple(args.channels.split(",")) if args.channels else None
    if args.snr is not None:
        if args.profile is None:
            raise AuvExciteError("--snr needs --profile (the response that sets the RMS)")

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
        process_noise=process_noise_from_args(args),
        sensor_bias=parse_assignments(args.sensor_bias, "--sensor-bias"),
        initial_state=parse_assignments(args.initial_state, "--initial-state"),
        current=current_from_args(args), current_drift=current_drift_from_args(args),
    )  # fmt: skip


def _player_config(args):

    plan = plan_from_profile(args.profile)
    envelope = parse_envelope(args.envelope)
    if envelope is None:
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
    if args.method_cutoff is not None and args.method != "filter-error":
        raise AuvExciteError("--method-cutoff is the filter-error method's; add --method "
                             "filter-error, or leave it out")  # fmt: skip
    return IdentifierConfig(
        key_vehicle=args.key_vehicle, trial_id=args.trial_id, out_dir=args.out,
        rrd=not args.no_rrd, rerun_connect=args.rerun_connect,
        rolling_period=args.rolling_period, end_grace=args.end_grace,
        exit_after_trial=not args.keep_running, start_timeout=args.start_timeout,
        disk_reserve=_mebibytes(args.disk_reserve_mb), zenoh=_zenoh(args),
        nuisances=nuisances_from_args(args), foxglove=args.foxglove, method=args.method,
        process_cutoff=(ProcessNoise().cutoff if args.method_cutoff is None
                        else args.method_cutoff),
    )  # fmt: skip


def _mebibytes(mb) -> int:
    if not (is_finite_number(mb) and mb >= 0):
        raise AuvExciteError(f"--disk-reserve-mb must be a finite number >= 0 [MiB], got {mb!r}")
    return int(mb * 2**20)


def _zenoh(args):

    zs = settings_from_args(args)
    if not zs.listen and not zs.connect and zs.config_file is None:
        # Alone on loopback with no flags: listen on a free port so others can connect.
        zs = ZenohSettings(listen=(f"tcp/127.0.0.1:{free_tcp_ports(1)[0]}",), mode=zs.mode)
    return zs


def run_node(args: argparse.Namespace) -> int:
    """Run the node named by ``args.node``; returns its exit code."""

    setup_logging(getattr(args, "verbose", False))
    stop = threading.Event()
    install_stop_handlers(stop, STOP_STACKS_AFTER)
    try:
        if args.node == "sim":
            summary = run_sim(_sim_config(args), stop)
        elif args.node == "player":
            summary = run_player(_player_config(args), stop)
        elif args.node == "identify":
            summary = run_identifier(_identifier_config(args), stop)
        elif args.node == "ros2-bridge":
            summary = run_bridge(_bridge_config(args), stop)
        else:  # argparse's choices make this unreachable
            raise AuvExciteError(f"unknown node {args.node!r}; choose player, sim or identify")
    except AuvExciteError as exc:
        print(f"auv-excite node {args.node}: {exc}", file=sys.stderr)
        return 2
    print_summary({"node": args.node, **asdict(summary)})
    return int(summary.exit_code)


def node_main(name: str, argv=None) -> int:
    """Entry of ``nodes/<name>.py``: parse ``argv`` for node ``name`` and run it."""
    parser = ArgumentParser(prog="auv-excite node")
    add_node_arguments(parser)
    args = parse_args(parser, [name, *(sys.argv[1:] if argv is None else argv)])
    return run_node(args)


# --------------------------------------------------------------------------------------
# Registration


def register_cli(subparsers) -> None:
    """Add ``node``, ``trial`` and ``replay`` to ``cli.py``'s sub-parsers; each sets
    ``func(args) -> int``."""

    p = subparsers.add_parser(
        "node", help="run one node (player, sim, identify, ros2-bridge) on its own"
    )
    add_node_arguments(p)
    p.set_defaults(func=run_node)
    p = subparsers.add_parser("trial", help="run a trial: player, simulated AUV, identifier")
    add_trial_arguments(p)
    p.set_defaults(func=run_trial)
    p = subparsers.add_parser("replay", help="re-estimate from a trial log")
    add_replay_arguments(p)
    add_replay_map_arguments(p)  # --map MAP.toml: other tools' logs (auv_excite.cli.logs)
    p.set_defaults(func=run_replay_dispatch)


def main(argv=None) -> int:
    """``python -m auv_excite.cli.middleware {node,trial,replay} …``."""
    parser = ArgumentParser(prog="auv-excite")
    register_cli(parser.add_subparsers(dest="command", required=True))
    args = parse_args(parser, argv)
    setup_logging(getattr(args, "verbose", False))
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
