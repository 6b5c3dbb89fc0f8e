"""What every node shares: stop handling, the bounded inbox its Zenoh callbacks feed,
refused-payload accounting and reports, sequenced publishers and the absolute-deadline
clock.

Zenoh callbacks run on Zenoh's threads, may run concurrently, swallow exceptions, and a
blocking callback stalls the sender; so a callback here only puts ``(key, payload,
receive time, publisher)`` into that publisher's ring buffer without blocking (a full ring
drops its oldest item and counts it), and the node's worker thread, which owns all state,
drains the rings in arrival order, a bounded number of items at a time.
"""

from __future__ import annotations

import base64
import faulthandler
import itertools
import json
import logging
import math
import numbers
import signal
import sys
import threading
import time
from collections import defaultdict, deque
from typing import Any

import zenoh

from auv_excite.core.errors import AuvExciteError
from auv_excite.middleware.contract import (
    MAX_PAYLOAD_BYTES,
    ContractError,
    ErrorReport,
    Keys,
    decode,
    encode,
    publisher_options,
)

__all__ = [
    "SUMMARY_PREFIX",
    "check_rate_factor",
    "parse_assignments",
    "parse_envelope",
    "is_finite_number",
    "NodeExit",
    "install_stop_handlers",
    "prefer_the_worker",
    "Inbox",
    "RingSubscription",
    "Item",
    "source_of",
    "Refusals",
    "ErrorReporter",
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
    lo, hi = RATE_FACTOR_RANGE
    if not (is_finite_number(rate_factor) and lo <= rate_factor <= hi):
        raise AuvExciteError(
            f"{what} must be a number in [{lo:g}, {hi:g}] [x real time], got {rate_factor!r}"
        )


def parse_assignments(items, what: str) -> dict[str, float]:
    """``["v=0.01", "vdot=2e-3,w=1"]`` -> ``{"v": 0.01, "vdot": 0.002, "w": 1.0}``."""
    out: dict[str, float] = {}
    for item in items or ():
        for part in str(item).split(","):
            if not part.strip():
                continue
            name, sep, value = part.partition("=")
            try:
                if not sep:
                    raise ValueError
                v = float(value)
                if not math.isfinite(v):
                    raise ValueError
            except ValueError:
                raise AuvExciteError(
                    f"{what}: {part!r} is not NAME=NUMBER (a finite number in SI units)"
                ) from None
            out[name.strip()] = v
    return out


def parse_envelope(items) -> dict[str, float] | None:
    """``--envelope`` arguments: None (none given: the player's default envelope), ``{}``
    (``none``: no envelope check) or the ``OUT=LIMIT`` limits; ``none`` together with limits
    is refused (which was meant?). The launcher and the player node both parse with this."""
    items = list(items or ())
    if not items:
        return None
    if any(str(e).strip().lower() == "none" for e in items):
        if len(items) > 1:
            raise AuvExciteError(
                f"--envelope {' --envelope '.join(map(str, items))}: 'none' switches the "
                "envelope off and cannot be given with limits; give either limits or none"
            )
        return {}
    return parse_assignments(items, "--envelope")


class NodeExit:
    """Exit codes of the nodes."""

    OK = 0
    FAILED = 1
    USAGE = 2
    ABORTED = 3  # the player aborted the trial (envelope, silence, lost vehicle)
    NOT_READY = 4  # the nodes a program waits for never appeared
    DIVERGED = 5  # the simulated vehicle's state left the finite numbers
    STORAGE = 6  # the log could not be written (disk full, I/O error)


#: GIL switch interval of a node process [s]. Zenoh delivers every sample on its own
#: threads, each taking the GIL for a callback; under a flood those threads take it back
#: as soon as they release it, and a worker that waits for it gets it only when the
#: switch interval forces a handoff (5 ms by default, paid at every blocking call of a
#: tick). At 0.2 ms a flood delays a tick by a fraction of a millisecond per call.
SWITCH_INTERVAL = 2e-4


def prefer_the_worker() -> None:
    """Shorten the GIL switch interval (:data:`SWITCH_INTERVAL`) for this process."""
    if sys.getswitchinterval() > SWITCH_INTERVAL:
        sys.setswitchinterval(SWITCH_INTERVAL)


#: A node still running this long after a stop signal writes every thread's stack to
#: its stderr, so that a shutdown that hangs says where [s]: past what a stopped node may
#: take (the identifier's ``drain_timeout``, 10 s, then Zenoh's bound on closing a
#: session, ``ZENOH_CLOSE_TIMEOUT``, 10 s), short of the trial launcher's SIGKILL
#: (``TrialSpec.stop_timeout``, 30 s).
STOP_STACKS_AFTER = 25.0


def install_stop_handlers(stop: threading.Event, stacks_after: float | None = None) -> None:
    """Make SIGINT and SIGTERM set ``stop`` (main thread only; elsewhere a no-op).

    Without a handler SIGTERM kills Python with no cleanup: the MCAP file would stay
    unfinished and the Zenoh session open.

    Parameters
    ----------
    stop : threading.Event
        Set by the first signal.
    stacks_after : float or None
        If given, a process still running this long after the first signal writes its
        threads' stacks to stderr (:mod:`faulthandler`; later signals do not move that
        time) [s]. The nodes use :data:`STOP_STACKS_AFTER`.
    """
    if threading.current_thread() is not threading.main_thread():
        return

    def handler(signum, _frame):
        log.info("signal %s: stopping", signal.Signals(signum).name)
        first = not stop.is_set()
        stop.set()
        if first and stacks_after is not None:
            try:
                faulthandler.dump_traceback_later(stacks_after, exit=False, file=sys.stderr)
            except Exception:  # no stderr with a file descriptor: nothing to write to
                pass

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


class Item:
    """One received payload (a plain slotted class: a flood creates one per sample).

    Attributes
    ----------
    key : str
        Key expression it arrived on.
    payload : bytes
        The raw payload.
    recv_ns : int
        Receive time [ns since epoch].
    source : str
        The publisher, ``"<zid>:<eid>"`` from Zenoh's source info (every publisher of this
        project sets it); ``""`` when the sample carries none, ``"local"`` for a payload the
        node produced itself.
    """

    __slots__ = ("key", "payload", "recv_ns", "source")

    def __init__(self, key: str, payload: bytes, recv_ns: int, source: str = ""):
        self.key, self.payload, self.recv_ns, self.source = key, payload, recv_ns, source

    def __repr__(self) -> str:
        return f"Item({self.key!r}, {len(self.payload)} bytes, {self.recv_ns}, {self.source!r})"

    @property
    def zid(self) -> str:
        """The publishing session's Zenoh id (``""`` if unknown)."""
        return self.source.partition(":")[0]


def source_of(sample) -> str:
    """``"<zid>:<eid>"`` of a Zenoh sample's source info, ``""`` when it has none."""
    info = sample.source_info
    if info is None:
        return ""
    sid = info.source_id
    return "" if sid is None else f"{sid.zid}:{sid.eid}"


class Inbox:
    """Ring buffers fed by Zenoh callbacks, one per ``(key, publisher)``, drained by the
    node's worker in arrival order.

    A publisher that floods a key overwrites only its own ring: the oldest of its items is
    dropped (newest wins) and counted in ``dropped_by[(key, source)]``, and no other
    publisher's items are lost or delayed beyond the ring's length. The work a flood can
    cause per drain is bounded by ``ring_size`` times the number of rings, itself bounded by
    ``max_streams`` (further publishers share one overflow ring per key).

    Parameters
    ----------
    ring_size : int
        Capacity of each ``(key, publisher)`` ring [items].
    max_streams : int
        Rings kept before new publishers share the overflow ring of their key [-].
    keys : collection of str, optional
        The keys the node reads: a payload on any other key (the identifier subscribes
        to ``auv/<vehicle>/*``) goes to one ring per publisher for all such keys, so that
        a publisher on many made-up keys cannot take up the rings.
    max_payload : int
        Largest payload copied [bytes]; a larger one is dropped and counted before it is
        copied out of Zenoh (the contract refuses it anyway).
    max_ring_bytes : int
        Most payload bytes a ring holds; its oldest items go first beyond that [bytes].

    Empty rings are removed, so a pop looks only at the rings that hold something.
    """

    OVERFLOW = "*overflow*"
    OTHER_KEYS = "*other keys*"

    def __init__(
        self,
        ring_size: int = 4096,
        max_streams: int = 64,
        *,
        keys=None,
        max_payload: int = MAX_PAYLOAD_BYTES,
        max_ring_bytes: int = 64 * 2**20,
    ):
        if ring_size < 1 or max_streams < 1:
            raise ValueError("ring_size and max_streams must be >= 1")
        self.ring_size = ring_size
        self.max_streams = max_streams
        self.keys = None if keys is None else frozenset(keys)
        self.max_payload = max_payload
        self.max_ring_bytes = max_ring_bytes
        self._bytes: dict[tuple[str, str], int] = defaultdict(int)
        self._rings: dict[tuple[str, str], deque] = {}
        self._arrivals = itertools.count()
        self._lock = threading.Lock()  # callbacks may run concurrently
        self._ready = threading.Event()
        self._pending = 0
        self.dropped_by: dict[tuple[str, str], int] = defaultdict(int)
        self.received = 0

    @property
    def dropped(self) -> int:
        """Items lost: overwritten in a full ring, or failed in the callback."""
        return sum(self.dropped_by.values())

    def _put(self, item: Item, *, bounded: bool = True) -> None:
        key = item.key if self.keys is None or item.key in self.keys else self.OTHER_KEYS
        stream = (key, item.source)
        with self._lock:
            self.received += 1
            ring = self._rings.get(stream)
            if ring is None:
                if bounded and len(self._rings) >= self.max_streams:
                    stream = (key, self.OVERFLOW)
                    ring = self._rings.get(stream)
                if ring is None:
                    ring = self._rings[stream] = deque(maxlen=self.ring_size if bounded else None)
            if ring.maxlen is not None and len(ring) == ring.maxlen:
                self.dropped_by[stream] += 1  # the append below drops the oldest
                self._bytes[stream] -= len(ring[0][1].payload)
                self._pending -= 1
            ring.append((next(self._arrivals), item))
            self._bytes[stream] += len(item.payload)
            self._pending += 1
            while bounded and self._bytes[stream] > self.max_ring_bytes and len(ring) > 1:
                _, old = ring.popleft()
                self._bytes[stream] -= len(old.payload)
                self.dropped_by[stream] += 1
                self._pending -= 1
            if not self._ready.is_set():  # set() takes a lock: only on the first item
                self._ready.set()

    def callback(self, sample) -> None:
        """The Zenoh subscriber callback: enqueue without blocking, never raise."""
        try:
            if len(sample.payload) > self.max_payload:  # not copied out of Zenoh at all
                with self._lock:
                    self.dropped_by[(self.OTHER_KEYS, "oversize")] += 1
                return
            self._put(
                Item(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns(),
                     source_of(sample))
            )  # fmt: skip
        except Exception:  # a callback must never raise into Zenoh
            with self._lock:
                self.dropped_by[("?", "callback")] += 1

    def put_local(self, key: str, payload: bytes) -> None:
        """Enqueue a payload this node produced itself (its ring is unbounded: never lost)."""
        self._put(Item(key, payload, time.time_ns(), "local"), bounded=False)

    def _pop(self) -> Item | None:
        with self._lock:
            best = None
            for stream, ring in self._rings.items():
                if best is None or ring[0][0] < best[1][0][0]:
                    best = (stream, ring)
            if best is None:
                self._ready.clear()
                return None
            stream, ring = best
            self._pending -= 1
            item = ring.popleft()[1]
            self._bytes[stream] -= len(item.payload)
            if not ring:  # only rings that hold something are kept (and scanned)
                del self._rings[stream]
                del self._bytes[stream]
            return item

    def get(self, timeout: float) -> Item | None:
        """Oldest item, or None after ``timeout`` [s]."""
        item = self._pop()
        if item is None and self._ready.wait(timeout):
            item = self._pop()
        return item

    def get_nowait(self) -> Item | None:
        """Oldest item, or None."""
        return self._pop()

    def drain(self, max_items: int) -> list[Item]:
        """Up to ``max_items`` of the oldest items (a bound on one tick's work)."""
        out = []
        while len(out) < max_items and (item := self._pop()) is not None:
            out.append(item)
        return out

    def pending(self) -> int:
        """Items waiting [-]."""
        with self._lock:
            return self._pending

    def pending_on(self, keys) -> int:
        """Items waiting on any of ``keys``, from any publisher [-]."""
        keys = frozenset(keys)
        with self._lock:
            return sum(len(ring) for (key, _), ring in self._rings.items() if key in keys)

    def count_drop(self, key: str, source: str, n: int = 1) -> None:
        """Count ``n`` items of ``(key, source)`` as dropped (taken but never handled)."""
        with self._lock:
            self.dropped_by[(key, source)] += n

    def discard_pending(self, count: bool = True) -> int:
        """Drop what is waiting (a node that stops), counted as dropped if ``count``;
        returns how many."""
        with self._lock:
            n = 0
            for stream, ring in self._rings.items():
                if count:
                    self.dropped_by[stream] += len(ring)
                n += len(ring)
            self._rings.clear()
            self._bytes.clear()
            self._pending = 0
            self._ready.clear()
            return n

    def drops_by_key(self) -> dict[str, dict[str, int]]:
        """``{key: {publisher: dropped}}`` (for summaries and the errors record)."""
        out: dict[str, dict[str, int]] = defaultdict(dict)
        with self._lock:
            for (key, source), n in self.dropped_by.items():
                if n:
                    out[key][source or "unknown"] = n
        return dict(out)


class RingSubscription:
    """A subscriber whose samples wait in Zenoh's own ring buffer (no Python callback, so
    no GIL taken per sample), pulled by the worker a bounded number at a time.

    Under a flood the ring keeps the newest ``capacity`` samples and drops the oldest
    inside Zenoh; the worker's cost per pull is at most ``max_items`` samples whatever
    arrives. A pull that finds the ring full counts in ``full_pulls`` (samples were
    probably dropped there); a lost sample of a publisher that numbers its samples (every
    publisher of this project) shows as a sequence gap.

    Parameters
    ----------
    session : zenoh.Session
    key : str
        Key expression subscribed to.
    capacity : int
        Ring size [samples].
    """

    def __init__(self, session, key: str, capacity: int):

        self.key = key
        self.capacity = capacity
        self._sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
        self.pulled = 0
        self.full_pulls = 0

    def pull(self, max_items: int, skip=None) -> tuple[list[Item], int]:
        """Up to ``max_items`` samples, oldest first, as :class:`Item`, and how many were
        skipped: a sample whose source ``skip(source)`` refuses is counted, not copied."""
        out, skipped = [], 0
        while len(out) + skipped < max_items:
            try:
                sample = self._sub.try_recv()
            except Exception:  # a closed channel: nothing more
                break
            if sample is None:
                break
            source = source_of(sample)
            if skip is not None and skip(source):
                skipped += 1
                continue
            out.append(
                Item(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns(), source)
            )
        self.pulled += len(out) + skipped
        if len(out) + skipped >= self.capacity:
            self.full_pulls += 1
        return out, skipped

    def undeclare(self) -> None:
        self._sub.undeclare()


class Refusals:
    """Counts refused payloads per (key, reason) and logs the first of each kind."""

    def __init__(self, node: str):
        self.node = node
        self.counts: dict[tuple[str, str], int] = defaultdict(int)

    def add(self, key: str, reason: str, detail) -> None:
        """Count a refusal; ``detail`` (a string, or a callable that makes it) is logged for
        the first of each (key, reason) only."""
        first = (key, reason) not in self.counts
        self.counts[(key, reason)] += 1
        if first:
            text = detail() if callable(detail) else detail
            log.warning("%s: refused a payload on %s (%s): %s", self.node, key, reason, text)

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
        except Exception as exc:  # decode refuses with ContractError; anything else is a bug
            log.exception("%s: decoding a payload on %s failed", self.node, item.key)
            self.add(item.key, "internal", f"{type(exc).__name__}: {exc}")
            return None


class ErrorReporter:
    """Publishes what a node refused on the vehicle's ``errors`` key, at a bounded rate.

    A refusal that matters to the people running the trial (a start for another trial, a
    command from a publisher that does not own the trial) is reported as an
    :class:`~auv_excite.middleware.contract.ErrorReport`; a flood of them costs at most ``max_rate``
    reports a second, and the reports left out are counted in ``suppressed``.

    Parameters
    ----------
    session : zenoh.Session
    keys : Keys
    node : str
        The reporting node's name.
    max_rate : float
        Most reports a second [1/s].
    """

    def __init__(self, session, keys: Keys, node: str, max_rate: float = 20.0):
        self.node = node
        self._pub = SeqPublisher(session, keys.errors, **publisher_options("errors"))
        self._min_gap_ns = int(1e9 / max_rate)
        self._last_ns = 0
        self.sent = 0
        self.suppressed = 0

    def report(self, key: str, reason: str, detail, payload: bytes = b"") -> bool:
        """Publish one report unless over the rate; returns whether it was sent.
        ``detail``: a string, or a callable that makes it (called only when sent)."""

        now = time.monotonic_ns()
        if now - self._last_ns < self._min_gap_ns:
            self.suppressed += 1
            return False
        self._last_ns = now
        detail = detail() if callable(detail) else detail
        seq, stamp = self._pub.stamp()
        raw = bytes(payload)
        try:
            self._pub.put(
                ErrorReport(
                    seq, stamp, self.node, str(key)[:1024], reason[:32], detail[:4096],
                    base64.b64encode(raw[:65536]).decode("ascii"), len(raw),
                )
            )  # fmt: skip
        except Exception:  # a report that cannot go out must not stop the node
            log.exception("%s: could not publish an error report", self.node)
            return False
        self.sent += 1
        return True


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
        self.id = self._pub.id  # every put names it in Zenoh's source info
        self.source = f"{self.id.zid}:{self.id.eid}"
        self.seq = 0

    def stamp(self) -> tuple[int, int]:
        """``(seq, stamp_ns)`` for the next message; the sequence advances."""
        seq = self.seq
        self.seq += 1
        return seq, time.time_ns()

    def put(self, msg) -> bytes:
        """Encode (validating) and publish ``msg``; returns the payload."""
        payload = encode(msg)
        self.put_payload(payload, msg.seq)
        return payload

    def put_payload(self, payload: bytes, seq: int) -> None:
        """Publish an encoded payload with the source info ``(this publisher, seq)``."""

        self._pub.put(payload, source_info=zenoh.SourceInfo(self.id, int(seq) & 0xFFFFFFFF))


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
