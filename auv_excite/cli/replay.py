"""``auv-excite replay LOG``: the command line of :mod:`auv_excite.middleware.replay`."""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path

from auv_excite.cli.common import add_json_argument, add_quiet_argument, check_json, emit_result
from auv_excite.cli.zenoh import add_zenoh_arguments, settings_from_args
from auv_excite.core.errors import AuvExciteError
from auv_excite.core.files import check_not_input, check_output_path
from auv_excite.middleware.nodes.common import check_rate_factor, install_stop_handlers
from auv_excite.middleware.nodes.identifier import format_table
from auv_excite.middleware.recording import read_log
from auv_excite.middleware.replay import publish_log, replay_log, write_review
from auv_excite.middleware.rosbag import RosbagExportError, export_ros2
from auv_excite.middleware.zenoh_config import build_config


def add_replay_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``auv-excite replay``."""

    parser.add_argument("log", help="MCAP log of a trial")
    add_json_argument(parser, "the estimate")
    add_quiet_argument(parser)
    parser.add_argument("--rrd", default=None, metavar="OUT.rrd", help="write a rerun review")
    parser.add_argument(
        "--publish", action="store_true", help="republish the log onto Zenoh on its timing"
    )
    parser.add_argument(
        "--rate-factor", type=float, default=1.0, help="speed of --publish (x real time)"
    )
    parser.add_argument(
        "--no-estimate", action="store_true",
        help="only --rrd / --publish / --export-ros2, no re-estimate",
    )  # fmt: skip
    parser.add_argument(
        "--export-ros2", default=None, metavar="OUT_DIR",
        help="also write the log as a rosbag2 folder (MCAP, CDR; standard ROS 2 types where "
        "they fit, the rest as auv_excite_msgs; needs the ros extra)",
    )  # fmt: skip
    add_zenoh_arguments(parser)


def run_replay(args: argparse.Namespace) -> int:
    """Run ``auv-excite replay``; returns the exit code.

    Options are checked before the log is read; the estimate is printed before the review
    is written and the log republished, so that neither can lose it.
    """

    settings = None
    try:
        if args.publish:
            check_rate_factor(args.rate_factor, "--rate-factor")
            settings = settings_from_args(args)
            if not (settings.listen or settings.connect or settings.config_file):
                raise AuvExciteError(
                    "--publish needs somewhere to publish: --connect ENDPOINT (a router or "
                    "the nodes), --listen ENDPOINT, or --zenoh-config FILE"
                )
            build_config(settings)  # a config file zenoh cannot load: now, not after estimating
        if args.rrd:
            check_output_path(args.rrd, "--rrd review")
            check_not_input(args.rrd, {"trial log": args.log}, "--rrd review")
        if args.export_ros2 and Path(args.export_ros2).exists():
            raise RosbagExportError(f"--export-ros2 {args.export_ros2!r} exists; give a new folder")
        check_json(args, {"trial log": args.log, "--rrd review": args.rrd})
        log = read_log(args.log)
    except AuvExciteError as exc:  # bad options; missing, unreadable or not an MCAP log
        print(f"auv-excite replay: {exc}", file=sys.stderr)
        return 2
    try:
        # decoded once for both the estimate and the review
        messages = log.decoded_messages() if args.rrd else None
        result = None if args.no_estimate else replay_log(log, messages=messages)
    except AuvExciteError as exc:  # a log with nothing to estimate, a failed fit: failed
        print(f"auv-excite replay: {exc}", file=sys.stderr)
        return 1
    if not log.finished:
        print(log.report(), file=sys.stderr)
    if result is not None:
        table = format_table(result.estimate, result.truth)
        if result.max_relative_difference is not None:
            table += (
                "\nlargest relative difference to the live final estimate: "
                f"{result.max_relative_difference:.3g}"
            )
        try:
            emit_result(args, table, result.as_dict())
        except OSError as exc:
            print(f"auv-excite replay: {exc}", file=sys.stderr)
            return 1
    try:
        if args.rrd:
            review = write_review(log, args.rrd, messages=messages)
            print(f"review written to {review}", file=sys.stderr)
        if args.export_ros2:
            counts = export_ros2(log, args.export_ros2)
            print(f"rosbag2 written to {args.export_ros2} ({sum(counts.values())} messages "
                  f"on {len(counts)} topics)", file=sys.stderr)  # fmt: skip
        if args.publish:
            stop = threading.Event()

            install_stop_handlers(stop)
            n = publish_log(log, settings, rate_factor=args.rate_factor, stop=stop)
            print(f"republished {n} messages", file=sys.stderr)
    except (AuvExciteError, OSError, RuntimeError) as exc:  # rerun raises RuntimeError
        print(f"auv-excite replay: {exc}", file=sys.stderr)
        return 1
    return 0
