"""Replay a trial log: re-estimate from the MCAP file alone, review it, or republish it.

The re-estimate uses the same window rule and the same estimator call as the live
identifier (:mod:`auv_excite.middleware.nodes.estimating`), on the payloads exactly as recorded,
so it reproduces the live final estimate (to rounding, 1e-9 relative). A log whose
recorder was killed is read up to its last complete chunk; the loss is reported.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from auv_excite.core.errors import AuvExciteError
from auv_excite.middleware.contract import (
    KINDS,
    Estimate,
    Measurement,
    Trial,
    Truth,
    publisher_options,
)
from auv_excite.middleware.nodes.common import check_rate_factor, sleep_until
from auv_excite.middleware.nodes.estimating import (
    assemble,
    estimate_message,
    identify,
    method_from_metadata,
    model_for_trial,
    nuisances_from_metadata,
    window_end,
)
from auv_excite.middleware.recording import VEHICLE_ATTACHMENT, LogContents, read_log
from auv_excite.middleware.review import ReviewLog
from auv_excite.middleware.zenoh_config import session_scope
from auv_excite.models.vehicle import loads_vehicle

__all__ = [
    "ReplayResult",
    "replay_log",
    "write_review",
    "publish_log",
]


@dataclass
class ReplayResult:
    """What a replay found.

    Attributes
    ----------
    estimate : Estimate
        The re-estimate (``source = "replay"``).
    live_final : Estimate or None
        The live final estimate recorded in the log, if any.
    max_relative_difference : float or None
        Largest ``|replay − live| / max(|live|, tiny)`` over estimates and CRLB stds [-].
    truth : dict
        True parameter values from the truth stream (empty if none) [SI].
    log : LogContents
        The log as read (completeness in ``log.report()``).
    """

    estimate: Estimate
    live_final: Estimate | None
    max_relative_difference: float | None
    truth: dict
    log: LogContents

    def as_dict(self) -> dict:
        """The ``replay --json`` document: the estimate message's shape plus the checks."""
        d = self.estimate.as_dict()
        d["live_final"] = None if self.live_final is None else self.live_final.as_dict()
        d["max_relative_difference"] = self.max_relative_difference
        d["truth"] = self.truth
        d["log"] = {
            "path": str(self.log.path),
            "finished": self.log.finished,
            "messages": len(self.log.messages),
            "size_bytes": self.log.size_bytes,
            "lost_bytes": self.log.lost_bytes,
            "report": self.log.report(),
            "sequences": self.log.sequence_gaps(),
        }
        return d


def _relative_difference(a: Estimate, b: Estimate) -> float:
    worst = 0.0
    pb = {p.name: p for p in b.parameters}
    for p in a.parameters:
        q = pb.get(p.name)
        if q is None:
            return math.inf
        for x, y in ((p.estimate, q.estimate), (p.crlb_std, q.crlb_std)):
            if x == y:
                continue
            worst = max(worst, abs(x - y) / max(abs(y), 1e-300))
    return worst


_REPLAY_KINDS = ("trial", "meas", "estimate", "truth")  # no commands or error reports needed


def replay_log(path: str | Path | LogContents, *, messages=None) -> ReplayResult:
    """Re-estimate a trial from its log.

    Parameters
    ----------
    path : str, Path or LogContents
        An MCAP log written by the identifier (finished or not), or what
        :func:`~auv_excite.middleware.recording.read_log` read of one.
    messages : list of (kind, message), optional
        The log already decoded (:meth:`LogContents.decoded_messages`, with at least the
        trial, measurement, estimate and truth kinds), so a caller that also reviews it
        decodes it once.

    Examples
    --------
    A log without a trial start has nothing to estimate, and says so:

    >>> import pathlib, tempfile
    >>> from auv_excite.middleware.contract import Keys, Measurement, encode
    >>> from auv_excite.middleware.recording import McapRecorder
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "t.mcap"
    >>> with McapRecorder(path, Keys()) as rec:
    ...     m = Measurement(0, 1, "t", 0, 0.0, 0.05, {"v": 0.0}, {"delta_r": 0.0})
    ...     rec.write(Keys().meas, encode(m), log_time_ns=1, publish_time_ns=1, seq=0)
    >>> replay_log(path)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    auv_excite.core.errors.AuvExciteError: ...: no trial start message in the log; nothing to ...
    """

    log = path if isinstance(path, LogContents) else read_log(path)
    if messages is None:
        messages = log.decoded_messages(_REPLAY_KINDS)
    else:
        messages = [(k, m) for k, m in messages if k in _REPLAY_KINDS]
    wanted = _identified_trial(log, messages)
    trial = end = None
    measurements, live_final, truth = [], None, {}
    for _, msg in messages:
        if msg.trial_id != wanted:
            continue
        if isinstance(msg, Trial) and msg.event == "start" and trial is None:
            trial = msg
        elif isinstance(msg, Trial) and msg.event in ("end", "aborted") and end is None:
            end = msg
        elif isinstance(msg, Measurement):
            measurements.append(msg)
        elif isinstance(msg, Estimate) and msg.final and msg.source == "live":
            live_final = msg
        elif isinstance(msg, Truth) and msg.theta:
            truth = dict(msg.theta)
    if trial is None:
        raise AuvExciteError(f"{log.path}: no trial start message in the log; nothing to estimate")
    model = model_for_trial(trial, vehicle=attached_vehicle(log))
    t_end, cut = _final_window(log, trial, end)
    data = assemble(trial, measurements, model, final=True, window_end=t_end, cut=cut)
    record = log.metadata.get("identification")
    result = identify(model, data, nuisances_from_metadata(record),
                      **method_from_metadata(record))  # fmt: skip
    est = estimate_message(result, data, trial.trial_id, final=True, seq=0, source="replay")
    diff = None if live_final is None else _relative_difference(est, live_final)
    return ReplayResult(est, live_final, diff, truth, log)


def attached_vehicle(log: LogContents):
    """The vehicle a log's identifier used (its ``vehicle.toml`` attachment), or ``None``
    for a log without one (written before logs carried it): the trial's vehicle name or
    path is then resolved on this machine."""
    data = log.attachments.get(VEHICLE_ATTACHMENT)
    if data is None:
        return None
    return loads_vehicle(data, where=f"{log.path}: attachment {VEHICLE_ATTACHMENT}")


def _final_window(log: LogContents, trial: Trial, end: Trial | None) -> tuple[float, str]:
    """The end of the final window [s] and why it is early: the ``trial_window`` the live
    identifier recorded (it saw who sent what), else the trial's end or abort message."""

    rec = log.metadata.get("trial_window") or {}
    if rec.get("trial_id") == trial.trial_id:
        try:
            t_end = float(rec.get("t_end_s", "nan"))
        except ValueError:
            t_end = math.nan
        if math.isfinite(t_end):
            return t_end, rec.get("reason", "")
    cut = f"trial aborted: {end.reason}" if end is not None and end.event == "aborted" else ""
    return window_end(trial, end), cut


def _identified_trial(log: LogContents, messages) -> str:
    """The trial a log is about: the one its identifier recorded in the MCAP ``trial``
    metadata (it may have been told ``--trial-id`` and recorded others' messages too), else
    the first trial started in the log, else the first trial its samples belong to (a
    recorder that missed the start)."""
    recorded = (log.metadata.get("trial") or {}).get("trial_id")
    if recorded:
        return recorded
    starts = [msg.trial_id for kind, msg in messages if kind == "trial" and msg.event == "start"]
    named = [msg.trial_id for _, msg in messages if msg.trial_id]
    return (starts or named or [""])[0]


def write_review(log: LogContents, rrd_path: str | Path, *, messages=None) -> Path:
    """Write the rerun review of a log's trial (see :func:`_identified_trial`) to ``rrd_path``
    (``messages``: the log as :meth:`LogContents.decoded_messages` gives it, if already
    decoded)."""

    if messages is None:
        messages = log.decoded_messages()
    with ReviewLog(rrd_path, trial_id=_identified_trial(log, messages)) as review:
        for kind, msg in messages:
            review.message(kind, msg)
    return Path(rrd_path)


def publish_log(log: LogContents, settings, *, rate_factor: float = 1.0, stop=None) -> int:
    """Republish every recorded message on its key with its original spacing (receive
    times), ``rate_factor`` times faster; returns how many were published.

    Parameters
    ----------
    log : LogContents
    settings : ZenohSettings
    rate_factor : float
        Speed-up [-], > 0.
    stop : threading.Event, optional
    """

    check_rate_factor(rate_factor)
    stop = stop or threading.Event()
    msgs = [m for m in log.messages if m.kind != "errors"]
    if not msgs:
        return 0
    n = 0
    with session_scope(settings) as session:
        pubs = {}
        t_log0, t_wall0 = msgs[0].log_time_ns, time.monotonic_ns()
        for m in msgs:
            deadline = t_wall0 + int((m.log_time_ns - t_log0) / rate_factor)
            if not sleep_until(deadline, stop):
                break
            pub = pubs.get(m.topic)
            if pub is None:
                options = publisher_options(m.kind) if m.kind in KINDS else {}
                pub = pubs[m.topic] = session.declare_publisher(m.topic, **options)
            pub.put(m.data)
            n += 1
    return n
