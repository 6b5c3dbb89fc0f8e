"""What every ``auv-excite`` command shares: the parser and its help format, ``--json``,
``--quiet``, the logging set-up and how a result is printed.

The convention (docs/CLI.md):

- ``--json [PATH|-]``: the result as JSON, on stdout with no PATH or ``-`` (the human
  table then goes to stderr, so that stdout parses), else written atomically to PATH.
- ``-q``/``--quiet``: no progress bar; with ``--json``, no table either. Errors and
  warnings still go to stderr; the result asked for is always written.
- ``--help`` shows every option's default.
- Only the ``auv_excite`` loggers are configured (to stderr); other libraries' loggers
  are left at Python's default (warnings and errors only).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import socket
import sys
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

from auv_excite.core.errors import AuvExciteError
from auv_excite.core.files import (
    check_json_destination,
    check_not_input,
    table_stream,
    write_json_result,
)
from auv_excite.identification.estimation import METHODS
from auv_excite.models.current import CurrentDrift
from auv_excite.models.nuisances import Nuisances
from auv_excite.models.process_noise import ProcessNoise

__all__ = [
    "add_method_argument",
    "add_nuisance_arguments",
    "add_sea_arguments",
    "current_from_args",
    "nuisances_from_args",
    "process_noise_from_args",
    "ArgumentParser",
    "HelpFormatter",
    "add_json_argument",
    "add_quiet_argument",
    "check_json",
    "emit_result",
    "parse_args",
    "setup_logging",
    "shown_default",
]

#: ``metavar`` of ``--json`` in every command's usage line
JSON_METAVAR = "PATH|-"


def shown_default(value: Any) -> str:
    """How ``--help`` writes a default: sequences space-separated (``none`` when empty)."""
    if isinstance(value, (list, tuple)):
        return " ".join(str(v) for v in value) if value else "none"
    return str(value)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every option that takes a value and is not required shows ``(default: X)`` after
    its help, ``(default: none)`` for None unless its help already says what the default
    is (``default 20 sway, 8 6-DOF``); flags (default off) show none. Descriptions keep
    their line breaks."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (
            not action.option_strings
            or action.nargs == 0
            or action.required
            or action.default is argparse.SUPPRESS
            or "%(default)" in text
            or (action.default is None and "default" in text)
        ):
            return text
        shown = "none" if action.default is None else shown_default(action.default)
        return f"{text} (default: {shown.replace('%', '%%')})"


class _ParseError(Exception):
    def __init__(self, parser: argparse.ArgumentParser, message: str):
        super().__init__(message)
        self.parser, self.message = parser, message


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser with :class:`HelpFormatter`; its sub-parsers are of this class
    too, so every command of ``auv-excite`` has the same help format."""

    _raise_errors = False  # set by parse_args while it may retry

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        if ArgumentParser._raise_errors:
            raise _ParseError(self, message)
        super().error(message)


def parse_args(parser: ArgumentParser, argv: Sequence[str] | None = None) -> argparse.Namespace:
    """``parser.parse_args(argv)``, and where that fails with ``--json`` followed by a word
    that is not an option, the same with ``--json -`` before that word: ``--json`` took no
    value before it could take a PATH, so ``auv-excite crlb --json PROFILE`` still means
    JSON on stdout. The first error is the one reported when neither parses."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ArgumentParser._raise_errors = True
    try:
        try:
            return parser.parse_args(argv)
        except _ParseError as first:
            for i, word in enumerate(argv[:-1]):
                if word == "--json" and not argv[i + 1].startswith("-"):
                    try:
                        return parser.parse_args([*argv[: i + 1], "-", *argv[i + 1 :]])
                    except _ParseError:
                        break
            error = first
    finally:
        ArgumentParser._raise_errors = False
    error.parser.error(error.message)
    raise AssertionError("unreachable")  # parser.error exits


def add_json_argument(parser: argparse.ArgumentParser, what: str = "the result", **kwargs) -> None:
    """``--json [PATH|-]``: ``what`` as JSON on stdout (no PATH, or ``-``) or into PATH."""
    parser.add_argument(
        "--json",
        nargs="?",
        const="-",
        metavar=JSON_METAVAR,
        help=f"{what} as JSON: to stdout with no PATH or '-' (the table then to stderr), "
        "else written atomically to PATH",
        **kwargs,
    )


def add_quiet_argument(parser: argparse.ArgumentParser, *, progress_alias: str | None = None):
    """``-q``/``--quiet``; ``progress_alias`` (``--no-progress``) is kept, hidden from
    ``--help``, for the progress bar alone (dest ``no_progress``)."""
    parser.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="no progress bar; with --json, no table either (errors and warnings still go "
        "to stderr)",
    )
    if progress_alias:
        parser.add_argument(
            progress_alias, dest="no_progress", action="store_true", help=argparse.SUPPRESS
        )


def show_progress(args: argparse.Namespace) -> bool:
    """Whether the command shows its progress bar (not with ``--quiet``/``--no-progress``)."""
    return not (getattr(args, "quiet", False) or getattr(args, "no_progress", False))


def check_json(args: argparse.Namespace, inputs: Mapping[str, object] | None = None) -> None:
    """Refuse, before the work, a ``--json`` PATH that cannot be written or that is one of
    the command's ``inputs`` (see :func:`auv_excite.core.files.check_not_input`)."""
    dest = getattr(args, "json", None)
    check_json_destination(dest)
    check_not_input(dest, inputs or {}, "--json")


def emit_result(
    args: argparse.Namespace, table: str | None, doc: Any = None, *, strict: bool = False
) -> None:
    """Print ``table`` (to stderr when the JSON goes to stdout; not at all with
    ``--quiet --json``), then write ``doc`` where ``--json`` says. ``strict``: refuse NaN
    and infinity (a document that writes them as null)."""
    dest = getattr(args, "json", None)
    quiet = getattr(args, "quiet", False)
    if dest is not None and strict:
        json.dumps(doc, allow_nan=False)  # ValueError before anything is printed
    if table is not None and not (quiet and dest is not None):
        stream = table_stream(dest)
        print(table, file=stream)
        stream.flush()
    if dest is not None:
        write_json_result(dest, doc, "--json")


class _StderrHandler(logging.StreamHandler):
    """A handler on whatever ``sys.stderr`` is when a record is logged (a test's capture,
    a redirection made after set-up)."""

    def __init__(self):
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value):
        pass


def setup_logging(verbose: bool = False) -> None:
    """Log the ``auv_excite`` loggers to stderr (INFO with ``-v``, else WARNING), and
    nothing else: other libraries' loggers (JAX's backend chatter, say) stay at Python's
    default, warnings and errors only, and the root logger is left alone."""
    logger = logging.getLogger("auv_excite")
    logger.setLevel(logging.INFO if verbose else logging.WARNING)
    if not any(getattr(h, "_auv_excite", False) for h in logger.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s: %(message)s"))
        handler._auv_excite = True  # one handler however often a command is set up
        logger.addHandler(handler)
    logger.propagate = False


# --------------------------------------------------------------------------------------
# Sea effects and nuisances: what the simulator does to the data, and what a fit estimates


def add_sea_arguments(parser: argparse.ArgumentParser) -> None:
    """``--sensor-bias OUT=VALUE`` and ``--initial-state STATE=VALUE``: the simulated
    vehicle's sensor offsets and start (the truth, not what a fit assumes)."""
    add_current_argument(parser)
    parser.add_argument(
        "--sensor-bias", action="append", default=None, metavar="OUT=VALUE",
        help="constant offset of an output's sensor [output units, SI], e.g. vdot=0.004",
    )  # fmt: skip
    parser.add_argument(
        "--initial-state", action="append", default=None, metavar="STATE=VALUE",
        help="where the vehicle starts [SI], e.g. v=0.15; default rest (6-DOF: trim)",
    )  # fmt: skip
    parser.add_argument(
        "--process-noise", type=float, default=0.0, metavar="RATIO",
        help="band-limited random forces on the vehicle, as the ratio of process-induced to "
        "measurement output variance [-] (0 none, 0.5 moderate, 2 strong)",
    )  # fmt: skip
    parser.add_argument(
        "--process-cutoff", type=float, default=2.0, metavar="RAD_S",
        help="corner frequency of the forces' first-order low-pass [rad/s]",
    )  # fmt: skip


def process_noise_from_args(args: argparse.Namespace) -> ProcessNoise | None:
    """The :class:`~auv_excite.models.process_noise.ProcessNoise` of ``--process-noise``
    and ``--process-cutoff`` (None when off)."""
    pn = ProcessNoise(ratio=args.process_noise, cutoff=args.process_cutoff)
    return pn if pn.active else None


def add_method_argument(parser: argparse.ArgumentParser, *, cutoff: bool = True) -> None:
    """``--method {output-error,filter-error}`` and (with ``cutoff``) ``--method-cutoff``:
    how a fit estimates (filter error for data with process noise)."""
    parser.add_argument(
        "--method", choices=METHODS, default=METHODS[0],
        help="the estimator: output error (fast), or filter error for data with process "
        "noise (a Kalman filter in the likelihood, the force variance estimated too)",
    )  # fmt: skip
    if not cutoff:
        return
    parser.add_argument(
        "--method-cutoff", type=float, default=None, metavar="RAD_S",
        help="filter-error: corner of the forces' low-pass it assumes [rad/s]; default "
        "--process-cutoff where there is one, else 2",
    )  # fmt: skip


def add_current_argument(parser: argparse.ArgumentParser) -> None:
    """``--current N,E,D | SPEED@DIRdeg | SPEED``: the simulated vehicle's ocean current."""
    parser.add_argument(
        "--current", default=None, metavar="N,E,D|SPEED@DIRdeg|SPEED",
        help="constant ocean current [m/s]: NED components, a horizontal speed flowing toward "
        "DIR degrees clockwise from north (0.3@90deg), or a speed toward east "
        "(0.3 = 0.3@90deg: across the heading of a vehicle starting at psi = 0; the sway "
        "model sees the east component); default still water",
    )  # fmt: skip


def add_current_drift_argument(parser: argparse.ArgumentParser) -> None:
    """``--current-drift STD@TAU``: the simulated current wanders about ``--current``."""
    parser.add_argument(
        "--current-drift", default=None, metavar="STD@TAU",
        help="the current wanders about --current (still water when not given): each "
        "horizontal NED component a first-order Gauss-Markov process of stationary std STD "
        "[m/s] and correlation time TAU [s], e.g. 0.05@120; none: a constant current",
    )  # fmt: skip


def current_drift_from_args(args: argparse.Namespace):
    """The :class:`~auv_excite.models.current.CurrentDrift` of ``--current-drift`` (None when
    not given).

    Examples
    --------
    >>> current_drift_from_args(argparse.Namespace(current_drift="0.05@120"))
    CurrentDrift(std=0.05, time_constant=120.0)
    """
    text = getattr(args, "current_drift", None)
    if text is None:
        return None
    std, at, tau = str(text).strip().partition("@")
    try:
        values = float(std), float(tau.strip().removesuffix("s"))
    except ValueError:
        values = None
    if not at or values is None:
        raise AuvExciteError(
            f"--current-drift: {text!r} is not STD@TAU (a std [m/s] and a correlation time "
            "[s], e.g. 0.05@120)"
        )
    return CurrentDrift(std=values[0], time_constant=values[1])


def current_from_args(args: argparse.Namespace) -> tuple[float, float, float] | None:
    """The NED current [m/s] of ``--current`` (None when not given); degrees only here.

    Examples
    --------
    >>> current_from_args(argparse.Namespace(current="0.3@90deg"))[1]
    0.3
    >>> current_from_args(argparse.Namespace(current="0.1,0.2,0"))
    (0.1, 0.2, 0.0)
    """
    text = getattr(args, "current", None)
    if text is None:
        return None
    text = str(text).strip()
    speed, at, direction = text.partition("@")
    try:
        if at:
            deg = direction.strip().removesuffix("deg").strip()
            s, d = float(speed), math.radians(float(deg))
            ned = (s * math.cos(d), s * math.sin(d), 0.0)
        else:
            parts = [float(p) for p in text.split(",")]
            if len(parts) not in (1, 3):
                raise ValueError
            ned = (0.0, parts[0], 0.0) if len(parts) == 1 else tuple(parts)
    except ValueError:
        raise AuvExciteError(
            f"--current: {text!r} is not N,E,D, SPEED@DIRdeg or SPEED (numbers, m/s and degrees)"
        ) from None
    if not all(math.isfinite(c) for c in ned):
        raise AuvExciteError(f"--current: {text!r} must be finite numbers")
    return tuple(float(c) for c in ned)


def add_nuisance_arguments(parser: argparse.ArgumentParser) -> None:
    """``--bias OUT[=VALUE]`` and ``--initial STATE[=VALUE|measured]``: the nuisances a fit
    estimates (no value) or knows, as the mapping file of a log writes them."""
    parser.add_argument(
        "--bias", action="append", default=None, metavar="OUT[=VALUE]",
        help="estimate the output's bias with the derivatives (OUT), or subtract a known one "
        "(OUT=VALUE) [output units]; repeat or comma-separate",
    )  # fmt: skip
    parser.add_argument(
        "--initial", action="append", default=None, metavar="STATE[=VALUE|measured]",
        help="estimate the initial state (STATE), take it from its output's first sample "
        "(STATE=measured) or give it (STATE=VALUE) [SI]; repeat or comma-separate",
    )  # fmt: skip
    parser.add_argument(
        "--current-estimate", action="append", default=None, nargs="?", const="all",
        metavar="COMP[=VALUE]",
        help="estimate the ocean current's component (COMP: v for sway, N, E, D for 6-DOF; "
        "no value or 'all': every one) with the derivatives, or give it (COMP=VALUE) [m/s]; "
        "needs an output of velocity over ground",
    )  # fmt: skip


def _choices(items, what: str, words: tuple[str, ...]) -> dict:
    out: dict = {}
    for item in items or ():
        for part in str(item).split(","):
            name, sep, value = (s.strip() for s in part.partition("="))
            if not name:
                continue
            if not sep:
                out[name] = "estimate"
            elif value in words:
                out[name] = value
            else:
                try:
                    out[name] = float(value)
                except ValueError:
                    raise AuvExciteError(
                        f"{what}: {part.strip()!r} is not NAME, NAME=NUMBER"
                        + "".join(f" or NAME={w}" for w in words)
                    ) from None
    return out


def nuisances_from_args(args: argparse.Namespace) -> Nuisances | None:
    """The :class:`~auv_excite.models.nuisances.Nuisances` of ``--bias``, ``--initial`` and
    ``--current-estimate`` (None when none is given)."""
    bias = _choices(getattr(args, "bias", None), "--bias", ())
    initial = _choices(getattr(args, "initial", None), "--initial", ("measured",))
    current = _choices(getattr(args, "current_estimate", None), "--current-estimate", ())
    if not (bias or initial or current):
        return None
    return Nuisances(bias=bias, initial=initial, current=current)


def add_scheduler_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """``--scheduler ADDRESS`` (default: ``DASK_SCHEDULER_ADDRESS``): run ``what`` on a
    Dask cluster's workers."""
    parser.add_argument(
        "--scheduler", default=os.environ.get("DASK_SCHEDULER_ADDRESS"), metavar="ADDRESS",
        help=f"spread {what} over a Dask cluster, e.g. tcp://10.0.0.5:8786 (taken from "
        "DASK_SCHEDULER_ADDRESS when set; unset: this machine); the numbers are the same "
        "for a seed (needs the dask extra)",
    )  # fmt: skip


@contextlib.contextmanager
def dask_cluster(address: str | None, error: type[Exception]) -> Iterator[tuple[Any, int]]:
    """(executor, worker threads) of the Dask cluster at ``address``; (None, 0) for none.

    A missing ``dask.distributed`` or an address that does not answer raises ``error``
    naming ``--scheduler``.
    """
    if not address:
        yield None, 0
        return
    try:  # the optional dask extra: only where a cluster is asked for
        from dask.distributed import Client
    except ImportError:
        raise error("--scheduler needs dask.distributed: pip install 'auv-excite[dask]'") from None
    host, _, port = address.removeprefix("tcp://").rpartition(":")
    if host and port.isdigit():  # a refused port fails now, not after Dask's 30 s of retries
        try:
            socket.create_connection((host.strip("[]"), int(port)), timeout=10).close()
        except OSError as exc:
            raise error(f"--scheduler {address}: cannot connect ({exc})") from None
    try:
        client = Client(address, timeout=30)
    except (OSError, TimeoutError, ValueError) as exc:
        raise error(f"--scheduler {address}: cannot connect ({exc})") from None
    with client:
        yield client.get_executor(), max(1, sum(client.nthreads().values()))
