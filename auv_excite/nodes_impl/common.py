"""What every node shares: stop handling, the bounded inbox its Zenoh callbacks feed,
refused-payload accounting, sequenced publishers and the absolute-deadline clock.

Zenoh callbacks run on Zenoh's threads, may run concurrently, swallow exceptions, and a
blocking callback stalls the sender; so a callback here only puts ``(key, payload,
receive time)`` into a bounded queue without blocking (a full queue counts a drop), and the
node's worker thread, which owns all state, drains it.
"""

from __future__ import annotations

import json
import logging
import math
import numbers
import queue
import signal
import sys
import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

from ..contract import ContractError, Keys, decode, encode

__all__ = [
    "SUMMARY_PREFIX",
    "check_rate_factor",
    "is_finite_number",
    "NodeExit",
    "install_stop_handlers",
    "Inbox",
    "Item",
    "Refusals",
    "SeqPublisher",
    "sleep_until",
    "print_summary",
    "wait_for_nodes",
]

log = logging.getLogger("auv_excite.nodes")

#: Prefix of the one-line JSON summary every node prints on exit (read by the launcher).
SUMMARY_PREFIX = "AUV_EXCITE_SUMMARY "


#: Speeds the player and the simulator clock a trial at [x real time].
RATE_FACTOR_RANGE = (1e-3, 1e3)


def is_finite_number(v) -> bool:
    """A real number (not a bool) that is neither NaN nor ±inf: what every timing, limit and
    speed setting of the nodes and the launcher must be before its range is checked."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def check_rate_factor(rate_factor, what: str = "rate_factor") -> None:
    """Refuse a speed outside :data:`RATE_FACTOR_RANGE` (every node and the trial launcher
    use this one check, so a trial is refused before its processes start)."""
    from ..errors import AuvExciteError

    lo, hi = RATE_FACTOR_RANGE
    if not (is_finite_number(rate_factor) and lo <= rate_factor <= hi):
        raise AuvExciteError(
            f"{what} must be a number in [{lo:g}, {hi:g}] [x real time], got {rate_factor!r}"
        )


class NodeExit:
    """Exit codes of the nodes."""

    OK = 0
    FAILED = 1
    USAGE = 2
    ABORTED = 3  # the player aborted the trial (envelope, silence, lost vehicle)
    NOT_READY = 4  # the nodes a program waits for never appeared
    DIVERGED = 5  # the simulated vehicle's state left the finite numbers


def install_stop_handlers(stop: threading.Event) -> None:
    """Make SIGINT and SIGTERM set ``stop`` (main thread only; elsewhere a no-op).

    Without a handler SIGTERM kills Python with no cleanup: the MCAP file would stay
    unfinished and the Zenoh session open.
    """
    if threading.current_thread() is not threading.main_thread():
        return

    def handler(signum, _frame):
        log.info("signal %s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


@dataclass(frozen=True)
class Item:
    """One received payload: key, raw bytes, receive time [ns since epoch]."""

    key: str
    payload: bytes
    recv_ns: int


class Inbox:
    """Bounded queue fed by Zenoh callbacks, drained by the node's worker.

    Parameters
    ----------
    maxsize : int
        Capacity [items]; when full, new items are dropped and counted in ``dropped``.
    """

    def __init__(self, maxsize: int = 100_000):
        self.queue: queue.Queue[Item] = queue.Queue(maxsize=maxsize)
        self.dropped = 0
        self._lock = threading.Lock()  # callbacks may run concurrently

    def callback(self, sample) -> None:
        """The Zenoh subscriber callback: enqueue without blocking, never raise."""
        try:
            self.queue.put_nowait(
                Item(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())
            )
        except Exception:  # queue.Full, or anything else: a callback must never raise
            with self._lock:
                self.dropped += 1

    def put_local(self, key: str, payload: bytes) -> None:
        """Enqueue a payload this node produced itself (waits if the queue is full)."""
        self.queue.put(Item(key, payload, time.time_ns()))

    def get(self, timeout: float) -> Item | None:
        """Next item, or None after ``timeout`` [s]."""
        try:
            return self.queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def get_nowait(self) -> Item | None:
        try:
            return self.queue.get_nowait()
        except queue.Empty:
            return None


class Refusals:
    """Counts refused payloads per (key, reason) and logs the first of each kind."""

    def __init__(self, node: str):
        self.node = node
        self.counts: dict[tuple[str, str], int] = defaultdict(int)

    def add(self, key: str, reason: str, detail: str) -> None:
        first = (key, reason) not in self.counts
        self.counts[(key, reason)] += 1
        if first:
            log.warning("%s: refused a payload on %s (%s): %s", self.node, key, reason, detail)

    def total(self) -> int:
        return sum(self.counts.values())

    def by_key(self) -> dict[str, int]:
        out: dict[str, int] = defaultdict(int)
        for (key, _), n in self.counts.items():
            out[key] += n
        return dict(out)

    def as_dict(self) -> dict[str, dict[str, int]]:
        out: dict[str, dict[str, int]] = defaultdict(dict)
        for (key, reason), n in self.counts.items():
            out[key][reason] = n
        return dict(out)

    def decode(self, keys: Keys, item: Item, expect: str | None = None) -> Any | None:
        """Decode ``item`` for its key's kind; on failure count it and return None."""
        kind = keys.kind_of(item.key)
        if kind is None or (expect is not None and kind != expect):
            self.add(item.key, "key", f"not a key this node reads ({item.key!r})")
            return None
        try:
            return decode(kind, item.payload)
        except ContractError as exc:
            self.add(item.key, exc.kind, str(exc))
            return None


class SeqPublisher:
    """A Zenoh publisher that numbers its messages from 0 and stamps them.

    Parameters
    ----------
    session : zenoh.Session
    key : str
        Key expression published on.
    """

    def __init__(self, session, key: str, **options):
        self.key = key
        self._pub = session.declare_publisher(key, **options)
        self.seq = 0

    def stamp(self) -> tuple[int, int]:
        """``(seq, stamp_ns)`` for the next message; the sequence advances."""
        seq = self.seq
        self.seq += 1
        return seq, time.time_ns()

    def put(self, msg) -> bytes:
        """Encode (validating) and publish ``msg``; returns the payload."""
        payload = encode(msg)
        self._pub.put(payload)
        return payload


def sleep_until(deadline_ns: int, stop: threading.Event | None = None, spin_ns: int = 2_000_000):
    """Wait until ``time.monotonic_ns() >= deadline_ns``: sleep to ``spin_ns`` before it,
    then spin, since sleeps here overshoot by up to milliseconds.

    Parameters
    ----------
    deadline_ns : int
        Absolute deadline on the monotonic clock [ns].
    stop : threading.Event, optional
        Returns early (False) once set.
    spin_ns : int
        Busy-wait margin before the deadline [ns].

    Returns
    -------
    bool
        True when the deadline was reached, False when stopped.
    """
    while True:
        rem = deadline_ns - time.monotonic_ns()
        if rem <= 0:
            return True
        if stop is not None and stop.is_set():
            return False
        if rem > spin_ns:
            if stop is not None:
                stop.wait((rem - spin_ns) / 1e9)
            else:
                time.sleep((rem - spin_ns) / 1e9)


def print_summary(summary: dict) -> None:
    """Print the node's one-line JSON summary (for people and for the launcher)."""
    sys.stdout.write(SUMMARY_PREFIX + json.dumps(summary, default=str) + "\n")
    sys.stdout.flush()


def wait_for_nodes(session, keys: Keys, names, timeout: float, stop: threading.Event) -> list[str]:
    """Poll liveliness until every node in ``names`` is alive; returns those still missing.

    Parameters
    ----------
    timeout : float
        Longest wait [s].
    """
    deadline = time.monotonic() + timeout
    missing = list(names)
    while missing and not stop.is_set():
        alive = set()
        for reply in session.liveliness().get(keys.nodes, timeout=0.5):
            if reply.ok is not None:
                alive.add(str(reply.ok.key_expr).rpartition("/")[2])
        missing = [n for n in names if n not in alive]
        if not missing or time.monotonic() > deadline:
            break
        stop.wait(0.1)
    return missing
