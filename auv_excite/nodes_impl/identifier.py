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
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..contract import (
    ContractError,
    Estimate,
    Keys,
    Measurement,
    Trial,
    Truth,
    check_trial_id,
    encode,
)
from ..errors import AuvExciteError
from ..recording import McapRecorder, SequenceTracker, free_log_stem
from ..zenoh_config import ZenohSettings, open_session
from .common import Inbox, NodeExit, Refusals
from .estimating import assemble, estimate_message, identify, model_for_trial

__all__ = ["IdentifierConfig", "IdentifierSummary", "run_identifier", "format_table"]

log = logging.getLogger("auv_excite.nodes.identifier")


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
        After the end message, longest wait for the window's last samples [s wall].
    exit_after_trial : bool
        Stop once the final estimate is recorded.
    chunk_size : int
        MCAP chunk size [bytes].
    flush_period : float
        Longest time a message stays unwritten [s].
    drain_timeout : float
        When stopped, longest time spent recording what was already received [s].
    zenoh : ZenohSettings
    """

    key_vehicle: str = "hydrolab300"
    trial_id: str | None = None
    out_dir: str | Path = "logs"
    rrd: bool = True
    rerun_connect: str | None = None
    rolling_period: float = 10.0
    min_rolling_samples: int = 40
    end_grace: float = 3.0
    exit_after_trial: bool = True
    chunk_size: int = 32 * 1024
    flush_period: float = 0.5
    drain_timeout: float = 10.0
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)

    def __post_init__(self):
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
    sequences: dict = field(default_factory=dict)
    rolling_estimates: int = 0
    final: dict | None = None
    theta_true: dict = field(default_factory=dict)
    trial_event: str = ""
    message: str = ""


class _Estimator(threading.Thread):
    """Runs estimation jobs off the worker thread; hands the payloads back to it."""

    def __init__(self, session, keys: Keys, inbox: Inbox):
        super().__init__(name="identifier-estimator", daemon=True)
        self.keys, self.inbox = keys, inbox
        import zenoh

        # Remote only: the worker records its own estimates from put_local, not twice.
        self.pub = session.declare_publisher(
            keys.estimate,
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
                result = identify(model, data)
                msg = estimate_message(result, data, trial.trial_id, final=final, seq=self.seq)
                payload = encode(msg)
                self.seq += 1
                self.pub.put(payload)
                self.inbox.put_local(self.keys.estimate, payload)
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
    inbox = Inbox(maxsize=200_000)
    # The session (listen endpoints) and the review (viewer URL) first: a setting that fails
    # leaves no log behind.
    recorder = review = None
    try:
        with open_session(config.zenoh) as session:
            if config.rrd or config.rerun_connect:
                from ..review import ReviewLog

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
            )
            sub = session.declare_subscriber(keys.all, inbox.callback)
            estimator = _Estimator(session, keys, inbox)
            estimator.start()
            token = session.liveliness().declare_token(keys.node("identifier"))
            try:
                _work(
                    config, keys, inbox, recorder, review, refusals, seqs, estimator, summary, stop
                )
            finally:
                token.undeclare()
                sub.undeclare()
                estimator.close()
                summary.message = "; ".join(estimator.failures) or summary.message
    finally:
        if recorder is not None:
            recorder.close()
        if review is not None:
            review.close()
    summary.recorded = dict(recorder.counts)
    summary.refused = refusals.as_dict()
    summary.dropped = inbox.dropped
    summary.sequences = seqs.summary()
    return summary


def _work(config, keys, inbox, recorder, review, refusals, seqs, estimator, summary, stop):
    trial: Trial | None = None
    model = None
    measurements: list[Measurement] = []
    next_rolling = config.rolling_period
    end_wall = None
    final_submitted = False
    window_complete = False
    drain_until = None  # once stopped: record what was already received, then return
    while True:
        if drain_until is None and stop.is_set():
            drain_until = time.monotonic() + config.drain_timeout
        item = inbox.get(timeout=0.05)
        if drain_until is not None and (item is None or time.monotonic() > drain_until):
            return
        if item is not None:
            kind = keys.kind_of(item.key)
            msg = None
            if kind is None:
                refusals.add(item.key, "key", "not a data key of this vehicle")
                recorder.write_refused(
                    item.key, item.payload, reason="key", detail="not a data key",
                    node="identifier", log_time_ns=item.recv_ns,
                )  # fmt: skip
            else:
                try:
                    from ..contract import decode

                    msg = decode(kind, item.payload)
                except ContractError as exc:
                    refusals.add(item.key, exc.kind, str(exc))
                    recorder.write_refused(
                        item.key, item.payload, reason=exc.kind, detail=str(exc),
                        node="identifier", log_time_ns=item.recv_ns,
                    )  # fmt: skip
            if msg is not None:
                recorder.write(
                    item.key, item.payload, log_time_ns=item.recv_ns,
                    publish_time_ns=msg.stamp_ns, seq=msg.seq,
                )  # fmt: skip
                stream = (item.key, msg.node) if kind == "errors" else item.key
                seqs.update(stream, msg.seq)
                # -- state
                if isinstance(msg, Trial):
                    if (
                        msg.event == "start"
                        and trial is None
                        and (config.trial_id is None or msg.trial_id == config.trial_id)
                    ):
                        try:
                            model = model_for_trial(msg)
                        except AuvExciteError as exc:
                            refusals.add(item.key, "semantic", str(exc))
                        else:
                            trial = msg
                            summary.trial_id = msg.trial_id
                            recorder.add_metadata("trial", _trial_metadata(msg))
                            if review is not None and summary.theta_true:
                                # θ may have come (at power-on, or just ahead of the
                                # start) before there was a trial to review
                                review.true_parameters(summary.theta_true)
                            log.info("identifier: trial %s started", msg.trial_id)
                    elif trial is not None and msg.trial_id == trial.trial_id and msg.event in (
                        "end", "aborted",
                    ):  # fmt: skip
                        end_wall = time.monotonic()
                        summary.trial_event = msg.event
                        recorder.add_metadata(f"trial_{msg.event}", _trial_metadata(msg))
                elif isinstance(msg, Measurement):
                    if trial is not None and msg.trial_id == trial.trial_id:
                        measurements.append(msg)
                        if msg.t >= trial.duration - msg.dt / 2:
                            window_complete = True
                elif isinstance(msg, Truth) and msg.theta:
                    summary.theta_true = dict(msg.theta)
                elif isinstance(msg, Estimate) and msg.final and trial is not None:
                    if msg.trial_id == trial.trial_id:
                        summary.final = msg.as_dict()
                        print(format_table(msg, summary.theta_true), flush=True)
                        if config.exit_after_trial:
                            _log_review(review, msg, trial, kind)
                            return
                elif isinstance(msg, Estimate):
                    summary.rolling_estimates += 1
                _log_review(review, msg, trial, kind)
        # -- estimation schedule
        if drain_until is not None:
            continue
        if trial is None or final_submitted:
            if final_submitted and estimator.final_failed.is_set() and config.exit_after_trial:
                summary.exit_code = NodeExit.FAILED
                return
            continue
        if end_wall is not None and (
            window_complete
            or summary.trial_event == "aborted"
            or time.monotonic() - end_wall > config.end_grace
        ):
            final_submitted = _submit(estimator, model, trial, measurements, final=True)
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
            if _submit(estimator, model, trial, measurements, final=False, block=block):
                next_rolling = measurements[-1].t + config.rolling_period


def _submit(estimator, model, trial, measurements, *, final: bool, block: int = 1) -> bool:
    try:
        data = assemble(trial, measurements, model, final=final, block=block)
    except AuvExciteError as exc:
        log.error("identifier: cannot estimate: %s", exc)
        estimator.failures.append(str(exc))
        return False
    return estimator.submit(model, trial, data, final) or not final


def _log_review(review, msg, trial, kind) -> None:
    # Nothing before this node's trial started (the review then follows that trial alone).
    if review is not None and trial is not None:
        review.message(kind, msg)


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
