"""The one Zenoh configuration helper every program uses.

Defaults touch no network: peer mode, listening on ``tcp/127.0.0.1:<port>``, multicast
scouting off, so a trial on one machine needs no router. Peers do not relay for each
other, so with scouting off every node is given the endpoints of the others
(``connect``), or all connect to one hub/router. A JSON5 file (``--zenoh-config``) switches
to a lab network (a router to connect to, an interface to listen on, TLS, access control);
flags given alongside it override the file's endpoints.
"""

from __future__ import annotations

import argparse
import json
import re
import socket
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .errors import AuvExciteError

__all__ = [
    "ZenohConfigError",
    "ZenohSettings",
    "build_config",
    "add_zenoh_arguments",
    "settings_from_args",
    "free_tcp_ports",
    "open_session",
    "mesh",
]

_ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|unixsock-stream|ws)/.+")
_MODES = ("peer", "client", "router")


def _check_endpoint(ep, role: str) -> None:
    """Refuse an endpoint zenoh would take without a word and never reach: a protocol we do
    not know, an address without ``host:port``, a port that is not 1–65535 (0, "any free
    port", only to listen on)."""
    usage = (
        "use <proto>/<host>:<port>, e.g. tcp/127.0.0.1:7447 (protocols: tcp, udp, tls, quic, "
        "ws; or unixsock-stream/<path>)"
    )
    if not isinstance(ep, str) or not _ENDPOINT_RE.match(ep):
        raise ZenohConfigError(f"Zenoh {role} endpoint {ep!r} is not valid; {usage}")
    proto, _, rest = ep.partition("/")
    addr = re.split(r"[?#]", rest, maxsplit=1)[0]  # endpoint metadata / config follow
    if proto == "unixsock-stream":
        if not addr:
            raise ZenohConfigError(f"Zenoh {role} endpoint {ep!r} names no socket path; {usage}")
        return
    host, sep, port = addr.rpartition(":")
    low = 0 if role == "listen" else 1
    if not (sep and host and port.isdigit() and low <= int(port) <= 65535):
        raise ZenohConfigError(
            f"Zenoh {role} endpoint {ep!r}: {addr!r} is not <host>:<port> with a port in "
            f"{low}–65535; {usage}"
        )


class ZenohConfigError(AuvExciteError):
    """A Zenoh endpoint, mode or config file is not usable."""


@dataclass(frozen=True)
class ZenohSettings:
    """Where a node listens and whom it connects to.

    Parameters
    ----------
    listen : tuple of str
        Endpoints to listen on, e.g. ``tcp/127.0.0.1:7447``. Empty: listen nowhere (the
        node then only connects out).
    connect : tuple of str
        Endpoints to connect to (the other nodes, a hub or a router).
    mode : str
        ``"peer"`` (default), ``"client"`` or ``"router"``.
    config_file : str or None
        A Zenoh JSON5 configuration file loaded first; the fields above override its
        endpoints only when given (non-empty).
    multicast_scouting : bool
        Leave False outside a lab: True lets Zenoh discover peers by UDP multicast.
    """

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    mode: str = "peer"
    config_file: str | None = None
    multicast_scouting: bool = False
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "listen", tuple(self.listen))
        object.__setattr__(self, "connect", tuple(self.connect))
        for role, eps in (("listen", self.listen), ("connect", self.connect)):
            for ep in eps:
                _check_endpoint(ep, role)
        if self.mode not in _MODES:
            raise ZenohConfigError(f"Zenoh mode {self.mode!r} is not one of {_MODES}")
        if self.config_file is not None and not Path(self.config_file).is_file():
            raise ZenohConfigError(f"Zenoh config file {self.config_file!r} does not exist")


def build_config(settings: ZenohSettings):
    """Build a ``zenoh.Config`` from ``settings``.

    Parameters
    ----------
    settings : ZenohSettings
        Endpoints, mode and optional file.

    Returns
    -------
    zenoh.Config
    """
    import zenoh

    if settings.config_file is not None:
        try:
            conf = zenoh.Config.from_file(settings.config_file)
        except Exception as exc:  # zenoh raises its own ZError
            raise ZenohConfigError(
                f"Zenoh config file {settings.config_file!r} could not be loaded: {exc}"
            ) from None
        if settings.mode != "peer":
            conf.insert_json5("mode", json.dumps(settings.mode))
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(settings.mode))
        conf.insert_json5(
            "scouting/multicast/enabled", json.dumps(bool(settings.multicast_scouting))
        )
        # With multicast off there is nothing to gossip about on loopback either.
        conf.insert_json5("scouting/gossip/enabled", "false")
        conf.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    if settings.config_file is not None:
        if settings.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        if settings.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    for key, value in settings.extra.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def open_session(settings: ZenohSettings):
    """Open a Zenoh session (use it in ``with``: a session with callbacks must be closed)."""
    import zenoh

    try:
        return zenoh.open(build_config(settings))
    except Exception as exc:
        raise ZenohConfigError(
            f"could not open a Zenoh session (listen={list(settings.listen)}, "
            f"connect={list(settings.connect)}): {exc}"
        ) from None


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
    g.add_argument("--zenoh-mode", choices=_MODES, default="peer", help="Zenoh session mode")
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


def free_tcp_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct TCP ports free on ``host`` right now (the OS picks them).

    Parameters
    ----------
    n : int
        How many ports, >= 1.
    host : str
        Interface address.
    """
    if n < 1:
        raise ZenohConfigError(f"free_tcp_ports: n must be >= 1, got {n}")
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind((host, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def mesh(ports: Sequence[int], host: str = "127.0.0.1") -> list[ZenohSettings]:
    """Settings for a full mesh of peers on ``host``: node i listens on ``ports[i]`` and
    connects to every other (peers do not relay for each other)."""
    eps = [f"tcp/{host}:{p}" for p in ports]
    return [
        ZenohSettings(listen=(eps[i],), connect=tuple(e for j, e in enumerate(eps) if j != i))
        for i in range(len(eps))
    ]
