"""The one Zenoh configuration helper every program uses.

Defaults touch no network: peer mode, listening on ``tcp/127.0.0.1:<port>``, multicast
and gossip scouting off, so a trial on one machine needs no router. Peers do not relay for
each other, so with scouting off every node is given the endpoints of the others
(``connect``), or all connect to one router. A JSON5 file (``--zenoh-config``) switches to
a lab network (a router to connect to, an interface to listen on, TLS, access control);
every key of :data:`SAFE_DEFAULTS` the file does not set keeps its loopback-only value, and
flags given alongside the file override its endpoints. Opening a session whose effective
configuration listens beyond loopback or scouts logs one warning (:func:`exposure`).

``auv-excite router FILE.json5`` runs a Zenoh router from a file (the hub of the TLS and
access-control setup of docs/MIDDLEWARE.md) until SIGINT or SIGTERM.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import re
import socket
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from auv_excite.core.errors import AuvExciteError

__all__ = [
    "ZenohConfigError",
    "ZenohSettings",
    "build_config",
    "free_tcp_ports",
    "open_session",
    "session_scope",
    "undeclare",
    "mesh",
    "SAFE_DEFAULTS",
    "exposure",
]

log = logging.getLogger("auv_excite.middleware.zenoh_config")

#: What a session gets for each key its settings and its config file leave unset: listen
#: on loopback only (per mode: a router on Zenoh's port 7447, a peer on any free port, a
#: client nowhere) and no multicast or gossip scouting. Zenoh's own defaults for these
#: keys listen on every interface (``tcp/[::]:7447`` / ``tcp/[::]:0``) and scout.
SAFE_DEFAULTS: dict[str, object] = {
    "listen/endpoints": {"router": ["tcp/127.0.0.1:7447"], "peer": ["tcp/127.0.0.1:0"],
                         "client": []},
    "scouting/multicast/enabled": False,
    "scouting/gossip/enabled": False,
}  # fmt: skip

_ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|unixsock-stream|ws)/.+")
MODES = ("peer", "client", "router")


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
        endpoints only when given (non-empty), and its mode when not ``"peer"``. The keys of
        :data:`SAFE_DEFAULTS` it does not set get their safe value.
    multicast_scouting : bool
        Leave False outside a lab: True lets Zenoh discover peers by UDP multicast. A
        config file's ``scouting.multicast.enabled``, when set, wins.
    extra : dict
        ``{key: value}`` inserted last (``zenoh.Config.insert_json5`` keys, e.g.
        ``"access_control"``).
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
        if self.mode not in MODES:
            raise ZenohConfigError(f"Zenoh mode {self.mode!r} is not one of {MODES}")
        if self.config_file is not None and not Path(self.config_file).is_file():
            raise ZenohConfigError(f"Zenoh config file {self.config_file!r} does not exist")


def build_config(settings: ZenohSettings):
    """Build a ``zenoh.Config`` from ``settings``.

    Without a config file: ``settings.mode``, ``listen``, ``connect`` and
    ``multicast_scouting``, gossip off. With one: the file, then ``settings.listen`` /
    ``settings.connect`` when non-empty and ``settings.mode`` when not ``"peer"``, then, for
    each key of :data:`SAFE_DEFAULTS` still at Zenoh's own default (the file did not set it),
    the safe value (``multicast_scouting`` for multicast). Last, ``settings.extra``.

    Parameters
    ----------
    settings : ZenohSettings
        Endpoints, mode and optional file.

    Returns
    -------
    zenoh.Config
    """

    if settings.config_file is not None:
        try:
            conf = zenoh.Config.from_file(settings.config_file)
        except Exception as exc:  # zenoh raises its own ZError
            raise ZenohConfigError(
                f"Zenoh config file {settings.config_file!r} could not be loaded: {exc}"
            ) from None
        if settings.mode != "peer":
            conf.insert_json5("mode", json.dumps(settings.mode))
        if settings.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        if settings.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(settings.mode))
        conf.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    # A loaded file is filled with Zenoh's defaults: a key that still equals the default of
    # a fresh zenoh.Config() was not set by the file (or was set to that very default).
    zenoh_default = zenoh.Config()
    safe = {**SAFE_DEFAULTS, "scouting/multicast/enabled": bool(settings.multicast_scouting)}
    for key, value in safe.items():
        if json.loads(conf.get_json(key)) == json.loads(zenoh_default.get_json(key)):
            conf.insert_json5(key, json.dumps(value))
    for key, value in settings.extra.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def _is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` (``<proto>/<host>:<port>[?…][#…]``) only reaches this machine:
    a 127.x, ::1 or ``localhost`` host, or a Unix socket. Anything else, ``0.0.0.0`` and
    ``[::]`` (every interface) and host names included, reaches beyond."""
    proto, _, rest = str(endpoint).partition("/")
    if proto == "unixsock-stream":
        return True
    host = re.split(r"[?#]", rest, maxsplit=1)[0].rpartition(":")[0]
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def exposure(conf) -> list[str]:
    """What the effective configuration ``conf`` opens beyond this machine: the listen
    endpoints of its mode that are not loopback, multicast scouting, gossip scouting (both
    on where unset: Zenoh's default). Empty for the defaults of :class:`ZenohSettings`.

    Parameters
    ----------
    conf : zenoh.Config

    Returns
    -------
    list of str
        One phrase per finding, e.g. ``"listens on tcp/0.0.0.0:7447"``.
    """
    mode = json.loads(conf.get_json("mode")) or "peer"
    endpoints = json.loads(conf.get_json("listen/endpoints"))
    if isinstance(endpoints, dict):  # a per-mode value
        endpoints = endpoints.get(mode) or []
    found = []
    wide = [ep for ep in endpoints if not _is_loopback(ep)]
    if wide:
        found.append(f"listens on {', '.join(wide)}")
    for key, what in (("multicast", "multicast scouting"), ("gossip", "gossip scouting")):
        if json.loads(conf.get_json(f"scouting/{key}/enabled")) in (None, True):
            found.append(f"{what} is on")
    return found


def open_session(settings: ZenohSettings):
    """Open a Zenoh session (close it: a session with callbacks must be closed;
    :func:`session_scope` does, and survives a close that fails).

    Logs one WARNING on ``auv_excite.middleware.zenoh_config`` when the session's configuration
    reaches beyond this machine (:func:`exposure`); the nodes log WARNING to stderr.
    """

    conf = build_config(settings)
    found = exposure(conf)
    if found:
        log.warning(
            "Zenoh session reaches beyond this machine: %s (config file: %s)",
            "; ".join(found),
            settings.config_file or "none",
        )
    try:
        return zenoh.open(conf)
    except Exception as exc:
        where = f", config file {settings.config_file}" if settings.config_file else ""
        raise ZenohConfigError(
            f"could not open a Zenoh session (listen={conf.get_json('listen/endpoints')}, "
            f"connect={conf.get_json('connect/endpoints')}{where}): {exc}"
        ) from None


#: Zenoh gives up closing a session after this long and reports an error (its
#: ``CloseBuilder`` default in zenoh/src/api/builders/close.rs) [s].
ZENOH_CLOSE_TIMEOUT = 10.0
#: A session close slower than this is logged as a WARNING [s].
SLOW_CLOSE = 1.0


@contextmanager
def session_scope(settings: ZenohSettings) -> Iterator[zenoh.Session]:
    """``with session_scope(settings) as session``: a session from :func:`open_session`,
    closed on the way out. A close that fails (Zenoh gives up after
    :data:`ZENOH_CLOSE_TIMEOUT`, with a peer's link still going away, say) is logged as a
    WARNING and not raised: the work done in the session stands, and the node goes on to
    report it.
    """
    session = open_session(settings)
    try:
        yield session
    finally:
        t0 = time.monotonic()
        try:
            session.close()
        except zenoh.ZError as exc:
            log.warning("Zenoh session did not close cleanly after %.1f s: %s",
                        time.monotonic() - t0, exc)  # fmt: skip
        else:
            if time.monotonic() - t0 > SLOW_CLOSE:
                log.warning("Zenoh session took %.1f s to close", time.monotonic() - t0)


def undeclare(*entities) -> None:
    """Undeclare Zenoh entities (tokens, subscribers, queryables) on a node's way out: one
    that fails (its link gone, say) is logged as a WARNING and the rest are still
    undeclared; closing the session undeclares whatever is left."""
    for entity in entities:
        try:
            entity.undeclare()
        except zenoh.ZError as exc:
            log.warning("Zenoh: undeclaring %s failed: %s", type(entity).__name__, exc)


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
