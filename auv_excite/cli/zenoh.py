"""Zenoh options shared by every networked command, and ``auv-excite router FILE.json5``:
a Zenoh router from a file."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

import zenoh

from auv_excite.cli.common import setup_logging
from auv_excite.middleware.zenoh_config import (
    MODES,
    ZenohConfigError,
    ZenohSettings,
    build_config,
    session_scope,
)


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--listen``, ``--connect``, ``--zenoh-mode`` and ``--zenoh-config`` to a parser."""
    g = parser.add_argument_group("Zenoh network (defaults: loopback only, no scouting)")
    g.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="endpoint of another node, hub or router (repeatable)",
    )
    g.add_argument("--zenoh-mode", choices=MODES, default="peer", help="Zenoh session mode")
    g.add_argument(
        "--zenoh-config",
        default=None,
        metavar="FILE.json5",
        help="Zenoh JSON5 configuration (lab network, TLS, access control)",
    )


def settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    """The :class:`ZenohSettings` given by the arguments of :func:`add_zenoh_arguments`."""
    return ZenohSettings(
        listen=tuple(args.listen or ()),
        connect=tuple(args.connect or ()),
        mode=args.zenoh_mode,
        config_file=args.zenoh_config,
    )


def add_router_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the argument of ``auv-excite router FILE.json5`` to ``parser``."""
    parser.add_argument("config", metavar="FILE.json5", help="Zenoh configuration of the router")


def run_router(args: argparse.Namespace) -> int:
    """``auv-excite router FILE.json5``: run a Zenoh router from the file (mode forced to
    ``router``, :data:`~auv_excite.middleware.zenoh_config.SAFE_DEFAULTS` for what the file
    leaves unset) until SIGINT or SIGTERM. Prints ``zenoh router <zid> listening on [...]``
    on stdout once open. Exit codes: 0 after a signal, 2 when the file or the session cannot
    be used."""
    setup_logging()
    zenoh.try_init_log_from_env()  # RUST_LOG=… shows zenoh's own log (the ACL's at trace)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        settings = ZenohSettings(mode="router", config_file=args.config)
        listen = json.loads(build_config(settings).get_json("listen/endpoints"))
        with session_scope(settings) as session:
            if isinstance(listen, dict):
                listen = listen.get("router", [])
            print(f"zenoh router {session.info.zid()} listening on {listen}", flush=True)
            while not stop.wait(0.5):
                pass
    except ZenohConfigError as exc:
        print(f"auv-excite router: {exc}", file=sys.stderr)
        return 2
    return 0
