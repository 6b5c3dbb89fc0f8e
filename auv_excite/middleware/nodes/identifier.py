"""The identification node: records, re-estimates, reviews.

Subscribes to every key of the vehicle. Its worker (the calling thread) owns all state:
it writes each payload to MCAP as it arrives (valid ones on their key's channel, refused
ones raw on ``errors``), feeds the rerun review, and collects the trial's measurements.
An estimator thread re-estimates on the data so far every ``rolling_period`` seconds of
vehicle time and on the whole window once the trial has ended; each estimate is
published on ``estimate`` and comes back through the worker's queue to be recorded like
any other message. The log is finished when the final estimate is recorded, or when the
node is stopped (SIGINT/SIGTERM).
"""

from __future__ import annotations

import logging
import math
import queue
import shutil
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from auv_excite.core.errors import AuvExciteError
from auv_excite.identification.estimation import METHODS
from auv_excite.middleware.contract import (
    KINDS,
    Command,
    ContractError,
    Estimate,
    Keys,
    Measurement,
    Trial,
    Truth,
    check_trial_id,
    decode,
    encode,
    publisher_options,
)
from auv_excite.middleware.live import LiveView
from auv_excite.middleware.nodes.common import Inbox, Item, NodeExit, Refusals, is_finite_number
from auv_excite.middleware.nodes.estimating import (
    assemble,
    estimate_message,
    identify,
    model_for_trial,
    nuisances_metadata,
    window_end,
)
from auv_excite.middleware.recording import (
    PROFILE_ATTACHMENT,
    VEHICLE_ATTACHMENT,
    McapRecorder,
    SequenceTracker,
    free_log_stem,
    mirror_channels,
)
from auv_excite.middleware.review import ReviewLog, euler_to_quaternion
from auv_excite.middleware.zenoh_config import ZenohSettings, session_scope, undeclare
from auv_excite.models.nuisances import Nuisances
from auv_excite.models.vehicle import vehicle_file

#: The states of a truth that carry the pose (NED position, zyx Euler angles).
_POSE_STATES = ("x", "y", "z", "phi", "theta", "psi")

__all__ = ["IdentifierConfig", "IdentifierSummary", "run_identifier", "format_table"]

log = logging.getLogger("auv_excite.nodes.identifier")

#: The longest wait after the window closes for its late samples, in end graces [-].
END_GRACE_LIMIT = 20
#: A pause of the worker loop longer than this is not counted in the end grace [s].
_STALL = 0.5


@dataclass(frozen=True)
class IdentifierConfig:
    """Settings of the identifier.

    Parameters
    ----------
    key_vehicle : str
        Vehicle name of the key prefix.
    trial_id : str or None
        Trial to identify (also the log file stem); None: the first trial announced, logs
        named ``identifier-<UTC time>``.
    out_dir : str or Path
        Folder of the ``.mcap`` and ``.rrd`` files.
    rrd : bool
        Write ``<trial>.rrd``.
    rerun_connect : str or None
        Also stream to a viewer at this URL (``rerun+http://127.0.0.1:9876/proxy``).
    rolling_period : float
        Vehicle time between rolling estimates [s]; 0 for none.
    min_rolling_samples : int
        Fewest samples a rolling estimate is tried on.
    end_grace : float
        After the end message, longest wait for the next of the window's samples [s wall]:
        the final estimate waits while they keep coming (a vehicle that lags behind real
        time), and is made on what came once none has for this long, or at the latest
        :data:`END_GRACE_LIMIT` times this long after the window closed (the end
        message, or a lost or silent player: ``player_timeout``). Time in which the node
        itself did not run (a pause of its loop over 0.5 s: starved of CPU) is not counted.
    exit_after_trial : bool
        Stop once the final estimate is recorded.
    chunk_size : int
        MCAP chunk size [bytes].
    flush_period : float
        Longest time a message stays unwritten [s].
    drain_timeout : float
        When stopped, longest time spent recording what was already received [s].
    start_timeout : float
        Longest wait for the start of a trial seen under way (its measurements, commands
        or end on the bus) while its player is queried for it; then exit 4 [s].
    player_timeout : float
        Longest wall time without a command from a running trial's player, and no end
        message, before its window is closed at the last command [s]. Silence is judged
        only with none of the player's command or trial messages waiting in the inbox, and
        time in which the node itself did not run is not counted. The closing is
        provisional, as is the one when the player's liveliness token goes away: the final
        estimate waits a further ``end_grace``, in which the player's end message sets the
        window, a command of a silent player reopens it (one that stalled, not died) and a
        late command of a lost one extends it.
    disk_reserve : int
        Free bytes under which the review (``.rrd``) stops so that the MCAP log keeps the
        disk [bytes]; 0 never stops it.
    ring_size : int
        Payloads kept per publisher and key before its oldest are dropped [-].
    nuisances : Nuisances or None
        Output biases and initial states estimated (or known) with the derivatives in the
        rolling and final estimates; recorded in the log's ``identification`` metadata so
        that a replay fits the same model.
    method : {"output-error", "filter-error"}
        The estimator of the rolling and final estimates: output error, or filter error
        for a vehicle that process noise (waves, turbulence) pushes, which estimates the
        ``nuisances`` as output error does; recorded in the ``identification`` metadata
        too.
    process_cutoff : float
        Filter error: the corner frequency of the disturbance forces' low-pass it assumes
        [rad/s].
    foxglove : str or None
        ``[HOST:]PORT`` of a Foxglove WebSocket server that shows every recorded message
        live (:class:`~auv_excite.middleware.live.LiveView`; host 127.0.0.1 by default);
        None for none.
    zenoh : ZenohSettings
    """

    key_vehicle: str = "hydrolab300"
    trial_id: str | None = None
    out_dir: str | Path = "logs"
    rrd: bool = True
    rerun_connect: str | None = None
    rolling_period: float = 10.0
    min_rolling_samples: int = 40
    end_grace: float = 10.0
    exit_after_trial: bool = True
    chunk_size: int = 32 * 1024
    flush_period: float = 0.5
    drain_timeout: float = 10.0
    start_timeout: float = 10.0
    player_timeout: float = 3.0
    disk_reserve: int = 64 * 2**20
    ring_size: int = 8192
    nuisances: Nuisances | None = None
    method: str = "output-error"
    process_cutoff: float = 2.0
    foxglove: str | None = None
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)

    def __post_init__(self):
        if self.method not in METHODS:
            raise AuvExciteError(f"method must be one of {list(METHODS)}, got {self.method!r}")
        if not (is_finite_number(self.process_cutoff) and self.process_cutoff > 0):
            raise AuvExciteError(
                f"process_cutoff must be a finite number > 0 [rad/s], got {self.process_cutoff!r}"
            )
        for name in ("player_timeout", "end_grace"):
            v = getattr(self, name)
            if not (is_finite_number(v) and v > 0):
                raise AuvExciteError(f"{name} must be a finite time > 0 [s], got {v!r}")
        if not (is_finite_number(self.start_timeout) and self.start_timeout > 0):
            raise AuvExciteError(
                f"start_timeout must be a finite time > 0 [s], got {self.start_timeout!r}"
            )
        if not (isinstance(self.disk_reserve, int) and self.disk_reserve >= 0):
            raise AuvExciteError(f"disk_reserve must be bytes >= 0, got {self.disk_reserve!r}")
        if not (isinstance(self.ring_size, int) and self.ring_size >= 1):
            raise AuvExciteError(f"ring_size must be an integer >= 1, got {self.ring_size!r}")
        if self.trial_id is not None:
            check_trial_id(self.trial_id)
        if not self.rolling_period >= 0:
            raise AuvExciteError(f"rolling_period must be >= 0 s, got {self.rolling_period}")
        if not self.end_grace > 0:
            raise AuvExciteError(f"end_grace must be > 0 s, got {self.end_grace}")


@dataclass
class IdentifierSummary:
    """What the identifier did (printed as its exit summary)."""

    exit_code: int = NodeExit.OK
    trial_id: str = ""
    mcap: str = ""
    rrd: str = ""
    recorded: dict = field(default_factory=dict)
    refused: dict = field(default_factory=dict)
    dropped: int = 0
    drops: dict = field(default_factory=dict)
    sequences: dict = field(default_factory=dict)
    review_stopped: str = ""
    foxglove: str = ""  # the live view's URL, when there is one
    foxglove_sent: int = 0  # messages sent on it
    rolling_estimates: int = 0
    final: dict | None = None
    theta_true: dict = field(default_factory=dict)
    trial_event: str = ""
    message: str = ""


class _Estimator(threading.Thread):
    """Runs estimation jobs off the worker thread; hands the payloads back to it."""

    def __init__(self, session, keys: Keys, inbox: Inbox, nuisances=None, fit=None):
        super().__init__(name="identifier-estimator", daemon=True)
        self.keys, self.inbox, self.nuisances = keys, inbox, nuisances
        self.fit = fit or {}  # method and process_cutoff of identify()

        # Remote only: the worker records its own estimates from put_local, not twice.
        self.pub = session.declare_publisher(
            keys.estimate,
            **publisher_options("estimate"),
            allowed_destination=zenoh.Locality.REMOTE,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        self.jobs: queue.Queue = queue.Queue()
        self.busy = threading.Event()
        self.seq = 0
        self.failures: list[str] = []
        self.final_failed = threading.Event()

    def submit(self, model, trial, data, final: bool) -> bool:
        """Queue a job; a rolling one is refused while another job is pending."""
        if not final and (self.busy.is_set() or not self.jobs.empty()):
            return False
        self.jobs.put((model, trial, data, final))
        return True

    def run(self) -> None:
        while True:
            job = self.jobs.get()
            if job is None:
                return
            self.busy.set()
            model, trial, data, final = job
            try:
                result = identify(model, data, self.nuisances, **self.fit)
                msg = estimate_message(result, data, trial.trial_id, final=final, seq=self.seq)
                payload = encode(msg)
                self.seq += 1
                self.inbox.put_local(self.keys.estimate, payload)  # recorded whatever happens
                try:
                    self.pub.put(payload)
                except Exception:  # the bus may be going away; the log has the estimate
                    log.exception("identifier: publishing an estimate failed")
            except (AuvExciteError, ContractError, ArithmeticError, ValueError) as exc:
                self._failed(final, f"{exc}")
            except Exception as exc:  # a bug: say so, keep the worker (and the node) alive
                log.exception("identifier: internal error in the estimator")
                self._failed(final, f"internal error {type(exc).__name__}: {exc}")
            finally:
                self.busy.clear()

    def _failed(self, final: bool, why: str) -> None:
        text = f"{'final' if final else 'rolling'} estimate failed: {why}"
        log.error("identifier: %s", text)
        self.failures.append(text)
        if final:  # the node stops waiting for an estimate that will not come
            self.final_failed.set()

    def close(self) -> None:
        self.jobs.put(None)
        self.join(timeout=60)


def format_table(estimate: Estimate, truth: dict | None = None) -> str:
    """The final table: parameter, estimate, CRLB std, and with the truth, error in σ."""
    truth = truth or {}
    head = f"{'parameter':<10} {'estimate':>14} {'crlb_std':>12}"
    if truth:
        head += f" {'true':>14} {'error':>12} {'err/std':>8}"
    lines = [head, "-" * len(head)]
    for p in estimate.parameters:
        line = f"{p.name:<10} {p.estimate:>14.6g} {p.crlb_std:>12.4g}"
        if p.name in truth:
            err = p.estimate - truth[p.name]
            ratio = err / p.crlb_std if p.crlb_std > 0 and math.isfinite(p.crlb_std) else math.nan
            line += f" {truth[p.name]:>14.6g} {err:>12.4g} {ratio:>8.2f}"
        lines.append(line)
    state = "converged" if estimate.converged else "NOT converged"
    lines.append(f"{estimate.n_samples} samples, {state}: {estimate.message}")
    return "\n".join(lines)


def run_identifier(config: IdentifierConfig, stop: threading.Event) -> IdentifierSummary:
    """Record and identify one trial (or until ``stop``).

    Parameters
    ----------
    config : IdentifierConfig
    stop : threading.Event
        Set by a signal handler: the files are finished and the node returns.
    """
    keys = Keys(config.key_vehicle)
    out = Path(config.out_dir)
    # a restarted node records to t1-2.mcap: it still identifies trial t1, and t1.mcap stays
    stem = free_log_stem(
        out, config.trial_id or time.strftime("identifier-%Y%m%dT%H%M%SZ", time.gmtime())
    )
    summary = IdentifierSummary(trial_id=config.trial_id or "", mcap=str(out / f"{stem}.mcap"))
    refusals = Refusals("identifier")
    seqs = SequenceTracker()
    inbox = Inbox(ring_size=config.ring_size, keys=[keys.key(k) for k in KINDS])
    # The session (listen endpoints) and the review (viewer URL) first: a setting that fails
    # leaves no log behind.
    recorder = review = live = None
    state = _State()
    try:
        with session_scope(config.zenoh) as session:
            if config.foxglove is not None:
                live = LiveView(config.foxglove, name=f"auv-excite identifier {stem}",
                                channels=mirror_channels(keys))  # fmt: skip
                summary.foxglove = f"ws://{live.host}:{live.port}"
            if config.rrd or config.rerun_connect:
                review = ReviewLog(
                    out / f"{stem}.rrd" if config.rrd else None,
                    connect=config.rerun_connect,
                    recording_id=stem,
                    trial_id=config.trial_id,
                )
                summary.rrd = str(review.rrd_path) if review.rrd_path else ""
            recorder = McapRecorder(
                out / f"{stem}.mcap",
                keys,
                chunk_size=config.chunk_size,
                flush_period=config.flush_period,
                mirror=live,
            )
            recorder.write_static_frames(log_time_ns=time.time_ns())
            state.review = review
            sub = session.declare_subscriber(keys.all, inbox.callback)
            live_sub = session.liveliness().declare_subscriber(
                keys.node("player"), lambda s: _liveliness(inbox, s)
            )
            estimator = _Estimator(session, keys, inbox, config.nuisances,
                                   {"method": config.method,
                                    "process_cutoff": config.process_cutoff})  # fmt: skip
            estimator.start()
            token = session.liveliness().declare_token(keys.node("identifier"))
            try:
                _work(config, keys, inbox, recorder, state, refusals, seqs, estimator, summary,
                      stop, session)  # fmt: skip
            except OSError as exc:  # the disk: keep what the MCAP has, say so, own exit code
                log.error("identifier: cannot write the log: %s", exc)
                summary.exit_code = NodeExit.STORAGE
                summary.message = f"cannot write the log {summary.mcap!r}: {exc}"
            except Exception as exc:  # the node's own failure: say so, exit 1
                log.exception("identifier: internal error")
                summary.exit_code = NodeExit.FAILED
                summary.message = f"internal error {type(exc).__name__}: {exc}"
            finally:
                undeclare(token, live_sub, sub)
                estimator.close()
                if estimator.failures:
                    summary.message = "; ".join([*estimator.failures, summary.message]).strip("; ")
                if summary.exit_code == NodeExit.OK and state.stopped_reason:
                    summary.exit_code = state.stopped_code
                    summary.message = "; ".join(
                        m for m in (state.stopped_reason, summary.message) if m
                    )
    finally:
        # received but never recorded: lost when the node stopped with a backlog; what comes
        # in after the work is done (final estimate recorded, or the drain caught up) is not
        left = inbox.discard_pending(count=state.drain_cut)
        if recorder is not None:
            try:
                _record_losses(recorder, inbox, seqs, left)
                recorder.close()
            except OSError as exc:
                summary.exit_code = NodeExit.STORAGE
                summary.message = summary.message or f"cannot finish the log: {exc}"
        if state.review is not None:
            try:
                state.review.close()
            except Exception:
                log.exception("identifier: closing the review failed")
        if live is not None:
            summary.foxglove_sent = live.sent
            live.close()
    summary.recorded = dict(recorder.counts) if recorder is not None else {}
    summary.refused = refusals.as_dict()
    summary.dropped = inbox.dropped
    summary.drops = inbox.drops_by_key()
    summary.sequences = seqs.summary()
    summary.review_stopped = state.review_stopped
    return summary


def _liveliness(inbox: Inbox, sample) -> None:
    """Liveliness of the player, as a local item ``(@node/player, b"PUT"|b"DELETE")``."""
    try:
        kind = str(sample.kind).rpartition(".")[2].encode()
        inbox.put_local(str(sample.key_expr), kind)
    except Exception:  # a callback must never raise into Zenoh
        log.exception("identifier: liveliness callback failed")


@dataclass
class _State:
    """What the worker knows of its trial."""

    review: object = None
    review_stopped: str = ""
    trial: Trial | None = None
    model: object = None
    owner: str = ""  # Zenoh id of the session that started the trial ('' if unknown)
    vehicle: str | None = None  # Zenoh id of the vehicle (bound on the trial's first sample)
    last_cmd_t: float | None = None  # profile time of the owner's last command [s]
    window_end: float | None = None  # the final window is t < window_end [s]
    window_reason: str = ""
    orphan: str = ""  # a trial seen in traffic whose start this node did not get
    orphan_since: float | None = None
    last_query: float = 0.0
    stopped_reason: str = ""
    stopped_code: int = NodeExit.OK
    early: list = field(default_factory=list)  # (zid, sample) of a trial whose start is missing
    drain_cut: bool = False
    idle_vehicle: str = ""  # Zenoh id of the publisher of samples outside any trial
    vehicle_left: bool = False  # after the end: the vehicle's samples no longer carry it
    last_cmd_wall: float | None = None  # monotonic time of the owner's last command [s]
    closed_by: str = ""  # "silent" or "lost": the window closed at the player's last command
    closed_wall: float | None = None  # ... at this monotonic time [s], for an end grace
    final_submitted: bool = False


#: Samples of a trial kept while its start is being recovered [-] (an hour at 20 Hz).
_MAX_EARLY = 72_000


def _record_losses(recorder, inbox: Inbox, seqs: SequenceTracker, left: int) -> None:
    """Say in the log what was lost: sequence gaps per publisher (in transport, or before
    this node joined) and payloads this node's inbox dropped."""
    now = time.time_ns()
    for (key, source), n in sorted(inbox.dropped_by.items()):
        if n:
            recorder.write_refused(
                key, b"", reason="dropped", node="identifier", log_time_ns=now,
                detail=f"{n} payloads from {source or 'an unknown publisher'} dropped by the "
                "identifier's inbox (that publisher sent faster than the log was written, or "
                "they arrived as the node stopped)",
            )  # fmt: skip
    for stream, n in sorted(seqs.gaps.items(), key=str):
        if n:
            key, source = stream if isinstance(stream, tuple) else (str(stream), "")
            recorder.write_refused(
                str(key), b"", reason="lost", node="identifier", log_time_ns=now,
                detail=f"{n} sequence numbers missing from publisher {source or 'unknown'} "
                "(lost in transport)",
            )  # fmt: skip


def _work(config, keys, inbox, recorder, state, refusals, seqs, estimator, summary, stop, session):
    measurements: list[Measurement] = []
    next_rolling = config.rolling_period
    end_wall = None
    ended_wall = None  # when the window was closed (end message or silent player); set
    # together with end_wall, which later samples move on
    final_submitted = False
    window_complete = False
    n_seen = 0  # measurements of the trial so far
    drain_until = None  # once stopped: record what was already received, then return
    next_disk_check = 0.0
    last_poll = None
    while True:
        now = time.monotonic()
        if last_poll is not None and now - last_poll > _STALL:
            # This loop did not poll for a while (the process starved of CPU or of the GIL,
            # which its Zenoh callbacks need too): no sample could come in, so that time
            # is neither waiting time of the end grace nor silence of the player.
            pause = now - last_poll
            if end_wall is not None:
                end_wall, ended_wall = end_wall + pause, ended_wall + pause
            if state.last_cmd_wall is not None:
                state.last_cmd_wall += pause
            if state.closed_wall is not None:
                state.closed_wall += pause
        last_poll = now
        if drain_until is None and stop.is_set():
            drain_until = time.monotonic() + config.drain_timeout
            if summary.final is None and (state.trial is not None or state.orphan):
                state.stopped_code = NodeExit.NOT_READY
                state.stopped_reason = (
                    f"stopped before the final estimate of trial "
                    f"{(state.trial.trial_id if state.trial else state.orphan)!r}"
                )
        item = inbox.get(timeout=0.05)
        if drain_until is not None and (item is None or time.monotonic() > drain_until):
            state.drain_cut = item is not None  # stopped with a backlog: what is left is lost
            if item is not None:  # taken from its ring, never recorded: lost too
                inbox.count_drop(item.key, item.source)
            return
        now = time.monotonic()
        if now >= next_disk_check:
            next_disk_check = now + 1.0
            _check_disk(config, state, recorder)
        if item is not None:
            try:
                done = _handle(config, keys, item, recorder, state, refusals, seqs, summary,
                               measurements)  # fmt: skip
            except OSError:
                raise
            except Exception as exc:  # one bad message: record why, keep the node
                log.exception("identifier: handling a payload on %s failed", item.key)
                refusals.add(item.key, "internal", f"{type(exc).__name__}: {exc}")
                done = None
            if done == "final":
                return
            if done == "resumed":  # the silent player spoke again: its window is open
                end_wall = ended_wall = None
            if done in ("end", "resumed", "moved"):  # the window's end moved: look again
                window_complete = False
            if done == "end" or (end_wall is not None and len(measurements) > n_seen):
                end_wall = time.monotonic()  # the end, or a later sample: the grace restarts
                ended_wall = end_wall if ended_wall is None else ended_wall
            n_seen = len(measurements)
            trial = state.trial
            if trial is not None and measurements and state.window_end is not None:
                last = measurements[-1]
                if last.t >= state.window_end - last.dt / 2 or state.vehicle_left:
                    window_complete = True
        now = time.monotonic()
        # -- a player that falls silent without a word (killed while another player's token
        # keeps the liveliness key alive, cut off): the window ends at its last command.
        # Judged only with none of the player's messages waiting in the inbox, so that
        # commands behind a backlog are not taken for silence.
        if (
            inbox.pending_on((keys.cmd, keys.trial)) == 0
            and state.trial is not None
            and state.window_end is None
            and state.last_cmd_wall is not None
            and now - state.last_cmd_wall > config.player_timeout
        ):
            _close_at_last_command(state, "silent", f"player silent: no command for "
                                   f"{config.player_timeout:g} s, no end message")  # fmt: skip
            log.warning("identifier: trial %s: %s", state.trial.trial_id, state.window_reason)
            end_wall = ended_wall = now
        # -- a trial seen without its start: ask the player, then give up with the reason
        if state.trial is None and state.orphan and drain_until is None:
            now = time.monotonic()
            if now - state.last_query > 1.0:
                state.last_query = now
                _query_start(session, keys, inbox)
            if now - state.orphan_since > config.start_timeout:
                summary.exit_code = NodeExit.NOT_READY
                summary.message = (
                    f"saw trial {state.orphan!r} on the bus but never its start, and its "
                    f"player did not answer a query for it within {config.start_timeout:g} s"
                )
                log.error("identifier: %s", summary.message)
                return
        # -- estimation schedule
        if drain_until is not None:
            continue
        trial = state.trial
        if trial is None or final_submitted:
            if final_submitted and estimator.final_failed.is_set() and config.exit_after_trial:
                summary.exit_code = NodeExit.FAILED
                return
            continue
        # a window closed at the player's last command waits an end grace for its word
        now = time.monotonic()
        provisional = state.closed_wall is not None and now - state.closed_wall <= config.end_grace
        if end_wall is not None and (
            now - ended_wall > END_GRACE_LIMIT * config.end_grace  # the bound on any wait
            or (not provisional and (window_complete or now - end_wall > config.end_grace))
        ):
            recorder.add_metadata(
                "trial_window",
                {"trial_id": trial.trial_id, "t_end_s": repr(state.window_end),
                 "reason": state.window_reason},
            )  # fmt: skip
            final_submitted = state.final_submitted = _submit(
                estimator, state.model, trial, measurements, final=True,
                window_end=state.window_end, cut=state.window_reason,
            )  # fmt: skip
            if not final_submitted:
                summary.exit_code = NodeExit.FAILED
                return
        elif (
            config.rolling_period > 0
            and not estimator.busy.is_set()
            and estimator.jobs.empty()
            and measurements
            and measurements[-1].t >= next_rolling
            and len(measurements) >= config.min_rolling_samples
        ):
            # Rolling windows are whole multiples of the rolling period, so their lengths
            # (and the compiled estimator) repeat from trial to trial.
            dt = trial.sample_period
            block = max(1, round(config.rolling_period / dt)) if dt > 0 else 1
            if _submit(estimator, state.model, trial, measurements, final=False, block=block):
                next_rolling = measurements[-1].t + config.rolling_period


def _close_at_last_command(state, by: str, reason: str) -> None:
    """Close the window at the end of the player's last command (``by`` "silent": no
    command for a while; "lost": its liveliness token went away), provisionally: the final
    estimate waits an end grace from now for the player's end message or later commands."""
    t_last = state.last_cmd_t
    state.window_end = state.trial.lead + (
        0.0 if t_last is None else t_last + state.trial.sample_period
    )
    state.window_reason, state.closed_by, state.closed_wall = reason, by, time.monotonic()


def _check_disk(config, state, recorder) -> None:
    """Stop the review (the .rrd) when the disk runs low, so the MCAP keeps the space."""
    if state.review is None or config.disk_reserve <= 0:
        return
    try:
        free = shutil.disk_usage(recorder.path.parent).free
    except OSError:
        return
    if free < config.disk_reserve:
        state.review_stopped = (
            f"review stopped: {free} bytes free on the log's disk, under the reserve of "
            f"{config.disk_reserve}; the MCAP log goes on"
        )
        log.warning("identifier: %s", state.review_stopped)
        try:
            state.review.close()
        except Exception:
            log.exception("identifier: closing the review failed")
        state.review = None


def _query_start(session, keys, inbox) -> None:
    """Ask the player for its trial's start message; the answer comes back as an item."""

    def on_reply(reply) -> None:
        try:
            if reply.ok is not None:
                rid = getattr(reply, "replier_id", None)
                source = f"{rid.zid}:{rid.eid}" if rid is not None else ""
                inbox._put(  # noqa: SLF001 - the inbox's own put, with the replier as source
                    Item(keys.trial, reply.ok.payload.to_bytes(), time.time_ns(), source),
                    bounded=False,
                )
        except Exception:
            log.exception("identifier: reading a trial query's reply failed")

    try:
        session.get(keys.trial, on_reply, timeout=1.0)
    except Exception:
        log.exception("identifier: querying the trial start failed")


def _refuse(recorder, refusals, item, reason: str, detail: str) -> None:
    refusals.add(item.key, reason, detail)
    recorder.write_refused(
        item.key, item.payload, reason=reason, detail=detail, node="identifier",
        log_time_ns=item.recv_ns,
    )  # fmt: skip
    n = refusals.counts[(item.key, reason)]
    if n & (n - 1) == 0:  # the 1st, 2nd, 4th, 8th ... of a kind: a flood logs O(log n) events
        recorder.write_event(
            f"refused {n} payload{'s' if n > 1 else ''} on {item.key} ({reason}); latest: "
            f"{detail}", level="warning", name="identifier", log_time_ns=item.recv_ns,
        )  # fmt: skip


def _foxglove(recorder, msg, item, ours: bool) -> None:
    """The Foxglove-native channels of a recorded message: the vehicle's true pose (a
    6-DOF truth with position), trial events and the final estimate."""
    if isinstance(msg, Truth) and ours and all(n in msg.x for n in _POSE_STATES):
        q = euler_to_quaternion(msg.x["phi"], msg.x["theta"], msg.x["psi"])
        recorder.write_pose([msg.x["x"], msg.x["y"], msg.x["z"]], q,
                            log_time_ns=item.recv_ns, stamp_ns=msg.stamp_ns)  # fmt: skip
    elif isinstance(msg, Trial):
        text = f"trial {msg.trial_id} {msg.event}" + (f": {msg.reason}" if msg.reason else "")
        level = "warning" if msg.event == "aborted" else "info"
        recorder.write_event(text, level=level, name="player", log_time_ns=item.recv_ns,
                             stamp_ns=msg.stamp_ns)  # fmt: skip
    elif isinstance(msg, Estimate) and msg.final and ours:
        recorder.write_event(
            f"final estimate of trial {msg.trial_id} on {msg.n_samples} samples: "
            f"{msg.message}", name="identifier", log_time_ns=item.recv_ns, stamp_ns=msg.stamp_ns,
        )  # fmt: skip


def _handle(config, keys, item, recorder, state, refusals, seqs, summary, measurements):
    """Record one item and update the trial state; returns ``"final"`` when the node is
    done, ``"end"`` when its trial ended (or its player was lost), ``"resumed"`` when a
    player judged silent spoke again, ``"moved"`` when a late command of a lost player
    moved the window's end, else None."""
    if item.source == "local" and "/@node/" in item.key:  # the player's liveliness
        if item.payload == b"DELETE" and state.trial is None:
            log.info("identifier: a player went away before this node saw its trial start")
        if (
            item.payload == b"DELETE"
            and state.trial is not None
            and (state.window_end is None or state.closed_by == "silent")
        ):
            # The token's loss may come ahead of the player's last data: zenoh-protocol
            # versions that send declarations at control priority (QoSType::DECLARE) let
            # them pass queued data. The closing waits the end grace for that data.
            _close_at_last_command(state, "lost", "player lost (its liveliness token went away)")
            log.warning("identifier: trial %s: %s", state.trial.trial_id, state.window_reason)
            return "end"
        return None
    kind = keys.kind_of(item.key)
    if kind is None:
        _refuse(recorder, refusals, item, "key", "not a data key of this vehicle")
        return None
    try:
        msg = decode(kind, item.payload)
    except ContractError as exc:
        _refuse(recorder, refusals, item, exc.kind, str(exc))
        return None
    trial = state.trial
    ours = trial is not None and getattr(msg, "trial_id", None) == trial.trial_id
    # -- who may speak for this node's trial
    if ours and kind in ("cmd", "trial") and state.owner and item.zid != state.owner:
        _refuse(recorder, refusals, item, "ownership",
                f"{kind} of trial {trial.trial_id!r} from {item.source or 'unknown'}, not from "
                "the player that started it")  # fmt: skip
        return None
    if kind == "meas" and trial is None and not getattr(msg, "trial_id", ""):
        state.idle_vehicle = item.zid  # who publishes samples outside any trial
    if (
        kind == "meas"
        and trial is not None
        and not ours
        and state.window_end is not None
        and item.zid == state.vehicle
    ):
        state.vehicle_left = True  # its samples no longer carry the trial: none will come
    if ours and kind in ("meas", "truth"):
        if state.vehicle is None and kind == "meas":
            # the vehicle that published outside the trial before it, else the first
            state.vehicle = state.idle_vehicle or item.zid
        if state.vehicle is not None and item.zid != state.vehicle:
            _refuse(recorder, refusals, item, "ownership",
                    f"{kind} of trial {trial.trial_id!r} from {item.source or 'unknown'}, not "
                    "from the vehicle that joined it")  # fmt: skip
            return None
    if ours and kind == "estimate" and item.source != "local":
        _refuse(recorder, refusals, item, "ownership",
                f"estimate of trial {trial.trial_id!r} from {item.source or 'unknown'}: only "
                "this identifier's own estimates are recorded for its trial")  # fmt: skip
        return None
    recorder.write(
        item.key, item.payload, log_time_ns=item.recv_ns, publish_time_ns=msg.stamp_ns,
        seq=msg.seq,
    )  # fmt: skip
    _foxglove(recorder, msg, item, ours)
    source = msg.node if kind == "errors" else item.source
    seqs.update((item.key, source), msg.seq)
    result = None
    if isinstance(msg, Trial):
        if (
            msg.event == "start"
            and trial is None
            and (config.trial_id is None or msg.trial_id == config.trial_id)
        ):
            try:
                state.model = model_for_trial(msg)
            except AuvExciteError as exc:
                refusals.add(item.key, "semantic", str(exc))
            else:
                state.trial = trial = msg
                state.owner = item.zid
                state.orphan, state.orphan_since = "", None
                # samples recorded before a recovered start belong to the window too: those
                # of the vehicle that published first
                early = [(z, m) for z, m in state.early if m.trial_id == msg.trial_id]
                if early:
                    state.vehicle = state.idle_vehicle or early[0][0]
                    measurements.extend(m for z, m in early if z == state.vehicle)
                state.early.clear()
                summary.trial_id = msg.trial_id
                recorder.add_metadata("trial", _trial_metadata(msg))
                recorder.add_metadata("identification", nuisances_metadata(
                    config.nuisances, config.method, config.process_cutoff))  # fmt: skip
                _attach_trial_files(recorder, msg, item.recv_ns)
                if state.review is not None and summary.theta_true:
                    # θ may have come (at power-on, or just ahead of the start) before
                    # there was a trial to review
                    state.review.true_parameters(summary.theta_true)
                log.info("identifier: trial %s started", msg.trial_id)
        elif ours and msg.event in ("end", "aborted") and not state.final_submitted:
            state.closed_by, state.closed_wall = "", None  # its own end counts
            summary.trial_event = msg.event
            state.window_end = window_end(trial, msg)
            state.window_reason = "" if msg.event == "end" else f"trial aborted: {msg.reason}"
            recorder.add_metadata(f"trial_{msg.event}", _trial_metadata(msg))
            result = "end"
        elif trial is None and msg.event in ("end", "aborted") and _wanted(config, msg):
            _orphan(state, msg.trial_id)
    elif isinstance(msg, Command):
        if ours and not msg.neutral:  # the neutral command after the last is no profile
            state.last_cmd_t = msg.t if state.last_cmd_t is None else max(state.last_cmd_t, msg.t)
        if ours:
            state.last_cmd_wall = time.monotonic()
            if state.closed_by == "silent" and not state.final_submitted:
                log.warning("identifier: trial %s: the silent player spoke again; its window "
                            "is open", trial.trial_id)  # fmt: skip
                state.window_end, state.window_reason = None, ""
                state.closed_by, state.closed_wall = "", None
                result = "resumed"
            elif state.closed_by == "lost" and not state.final_submitted and not msg.neutral:
                # a command the lost player sent before its token went: the window grows
                _close_at_last_command(state, "lost", state.window_reason)
                result = "moved"
        elif trial is None and msg.trial_id and _wanted(config, msg):
            _orphan(state, msg.trial_id)
    elif isinstance(msg, Measurement):
        if ours:
            measurements.append(msg)
        elif trial is None and msg.trial_id and _wanted(config, msg):
            _orphan(state, msg.trial_id)
            if len(state.early) < _MAX_EARLY:
                state.early.append((item.zid, msg))
    elif isinstance(msg, Truth) and msg.theta and (ours or not msg.trial_id or trial is None):
        summary.theta_true = dict(msg.theta)
    elif isinstance(msg, Estimate) and msg.final and ours:  # this node's own final estimate
        summary.final = msg.as_dict()
        print(format_table(msg, summary.theta_true), flush=True)
        if config.exit_after_trial:
            _log_review(state.review, msg, trial, kind)
            return "final"
    elif isinstance(msg, Estimate) and ours:
        summary.rolling_estimates += 1
    _log_review(state.review, msg, trial, kind)
    return result


def _wanted(config, msg) -> bool:
    return config.trial_id is None or msg.trial_id == config.trial_id


def _orphan(state, trial_id: str) -> None:
    if not state.orphan:
        state.orphan, state.orphan_since = trial_id, time.monotonic()
        log.warning("identifier: trial %s is under way but its start was missed", trial_id)


def _submit(
    estimator, model, trial, measurements, *, final: bool, block: int = 1,
    window_end: float | None = None, cut: str = "",
) -> bool:  # fmt: skip
    try:
        data = assemble(
            trial, measurements, model, final=final, block=block, window_end=window_end, cut=cut
        )
    except AuvExciteError as exc:
        log.error("identifier: cannot estimate: %s", exc)
        estimator.failures.append(str(exc))
        return False
    return estimator.submit(model, trial, data, final) or not final


def _log_review(review, msg, trial, kind) -> None:
    # Nothing before this node's trial started (the review then follows that trial alone).
    if review is not None and trial is not None:
        review.message(kind, msg)


def _attach_trial_files(recorder, msg: Trial, now_ns: int) -> None:
    """Attach the announced profile and the vehicle file the model was built from, so the
    log replays where neither file is (the vehicle is the one this node identifies with:
    it has just been loaded, so it is readable)."""
    if msg.profile:
        recorder.add_attachment(PROFILE_ATTACHMENT, msg.profile.encode("utf-8"), log_time_ns=now_ns)
    try:
        data = Path(vehicle_file(msg.vehicle or "hydrolab300")).read_bytes()
    except OSError as exc:  # removed since it was loaded: the log says so
        log.warning("identifier: vehicle file not attached: %s", exc)
        return
    recorder.add_attachment(VEHICLE_ATTACHMENT, data, log_time_ns=now_ns)


def _trial_metadata(msg: Trial) -> dict:
    return {
        "trial_id": msg.trial_id,
        "event": msg.event,
        "profile_name": msg.profile_name,
        "profile_hash": msg.profile_hash,
        "model": msg.model,
        "vehicle": msg.vehicle,
        "channels": ",".join(msg.channels),
        "identified": ",".join(msg.identified),
        "sample_period_s": msg.sample_period,
        "duration_s": msg.duration,
        "lead_s": msg.lead,
        "rate_factor": msg.rate_factor,
        "n_commands": msg.n_commands,
        "reason": msg.reason,
        **{f"design.{k}": v for k, v in msg.design.items()},
    }
