"""The player node: plays a profile onto ``cmd`` on absolute deadlines, and supervises.

Before playing it waits for the vehicle (and any other required node) to be alive by
Zenoh liveliness and for its first measurement; it then announces the trial, publishes
command ``k`` at ``t0 + k · T / rate_factor`` (monotonic clock, drift-free: each deadline is
computed from the start, never from the previous wake-up), and announces the end.

A watcher thread owns the supervision state: it drains the measurements, checks the
envelope ``|z_j − y0_j| ≤ λ_j`` (``y0`` the outputs at trim), notices silence longer than
``silence_timeout``, the loss of any required node's liveliness token, and a vehicle that
does not join the trial, and on any of these aborts: neutral command, an ``aborted`` trial
message with the reason, exit code 3.

The player never plays without its supervisor: the watcher catches whatever goes wrong in
it and aborts, and the playing loop checks before every command that the watcher is alive
and has looked at its inputs within ``max(0.5 s, 10 periods)``; if not, it aborts with the
reason itself.

Measurements are taken from one vehicle: the publisher of the first valid measurement
(Zenoh source info), to which the player binds before announcing the trial. Measurements
from any other publisher are refused (reason ``source``) without being decoded. Once the
trial runs, the vehicle has joined it when a measurement carrying its ``trial_id`` applies
one of this player's commands (its ``cmd_stamp_ns`` is one the player sent); only those
are checked against the envelope, the trial aborts when none comes within the lead plus
``max(silence_timeout, 1 s)``, and again when they stop for ``silence_timeout`` (the
vehicle released the trial, or applies another player's commands). While
the trial runs the player answers queries on ``trial`` with its start message, so that an
identifier that missed the announcement can recover it.
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from auv_excite.core.errors import AuvExciteError
from auv_excite.middleware.contract import (
    Command,
    Keys,
    Measurement,
    Trial,
    check_trial_id,
    publisher_options,
)
from auv_excite.middleware.nodes.common import (
    Inbox,
    Item,
    NodeExit,
    Refusals,
    SeqPublisher,
    check_rate_factor,
    is_finite_number,
    prefer_the_worker,
    sleep_until,
    wait_for_nodes,
)
from auv_excite.middleware.recording import SequenceTracker
from auv_excite.middleware.zenoh_config import ZenohSettings, session_scope, undeclare
from auv_excite.models import MODEL_KINDS, build_model
from auv_excite.models.simulation import simulate
from auv_excite.signals.profiles import load_profile

__all__ = [
    "PlayPlan",
    "PlayerConfig",
    "PlayerSummary",
    "plan_from_profile",
    "default_envelope",
    "run_player",
]

log = logging.getLogger("auv_excite.nodes.player")


@dataclass(frozen=True)
class PlayPlan:
    """What to play: a profile reduced to what the player needs.

    Parameters
    ----------
    name : str
        Profile name.
    profile_hash : str
        SHA-256 of the profile's canonical JSON, hex.
    model, vehicle : str
        Model kind and vehicle the profile was designed for.
    channels : tuple of str
        Input channels, the columns of ``u``.
    identified : tuple of str
        Parameters the trial identifies.
    sample_period : float
        Profile sample period [s].
    u : ndarray [N, m]
        Commands [rad] for fins, [N] for thrust.
    lower, upper : ndarray [m]
        Bounds the commands are clipped to (the actuator limits of the profile's model,
        which :func:`auv_excite.signals.profiles.load_profile` already checks) [units of ``u``].
    design : dict
        Design metadata (criterion, seed, ...), str/number/bool values.
    profile_text : str
        The profile document, embedded in the trial start so the log is self-contained.
    """

    name: str
    profile_hash: str
    model: str
    vehicle: str
    channels: tuple
    identified: tuple
    sample_period: float
    u: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    design: dict = field(default_factory=dict)
    profile_text: str = ""

    def __post_init__(self):
        u = np.asarray(self.u, dtype=float)
        if u.ndim != 2 or u.shape[1] != len(self.channels) or u.shape[0] < 1:
            raise AuvExciteError(
                f"play plan {self.name!r}: u must be [N, {len(self.channels)}] with N >= 1, "
                f"got {u.shape}"
            )
        if not np.all(np.isfinite(u)):
            raise AuvExciteError(f"play plan {self.name!r}: u has NaN or inf")
        if not (np.isfinite(self.sample_period) and self.sample_period > 0):
            raise AuvExciteError(
                f"play plan {self.name!r}: sample_period must be > 0 s, got {self.sample_period}"
            )
        object.__setattr__(self, "u", u)

    @property
    def duration(self) -> float:
        """Length of the profile [s]."""
        return self.u.shape[0] * self.sample_period


def plan_from_profile(path: str | Path) -> PlayPlan:
    """Load a profile file (:mod:`auv_excite.signals.profiles`) into a :class:`PlayPlan`.

    Parameters
    ----------
    path : str or Path
        A profile JSON file.
    """

    path = Path(path)
    p = load_profile(path)  # a missing or malformed file is refused here, with its name
    text = path.read_text(encoding="utf-8")
    model = p.build_model()
    design = {str(k): v for k, v in p.design.items() if isinstance(v, (str, int, float, bool))}
    return PlayPlan(
        name=p.name,
        profile_hash=p.content_hash(),
        model=model.kind,
        vehicle=p.vehicle,
        channels=tuple(model.input_names),
        identified=tuple(model.parameter_names),
        sample_period=float(p.sample_period),
        u=np.asarray(p.u, dtype=float),
        lower=model.input_lower,
        upper=model.input_upper,
        design=design,
        profile_text=text,
    )


def default_envelope(
    plan: PlayPlan, *, factor: float = 2.0, snr: float = 10.0, draws: int = 16, seed: int = 0
) -> dict:
    """Envelope from what the plan does to vehicles of the prior: ``λ_j = factor ·
    max_θ max_i |y_ij(θ) − y0_j| + 6 · RMS(y_j) / snr`` [output units], the maximum taken
    over the nominal parameters and ``draws`` uniform draws from the prior box (a surge
    derivative 25 % off moves the trim speed itself), the second term keeping measurement
    noise at the given SNR from tripping it.

    Parameters
    ----------
    factor : float
        Margin over the largest excursion [-].
    snr : float
        Lowest SNR the measurements will have [-].
    draws : int
        Prior draws simulated besides the nominal [-].
    seed : int
        Seed of the draws (the envelope is reproducible).
    """

    for name, v in (("factor", factor), ("snr", snr)):
        # a NaN or a limit <= 0 would leave outputs without a limit: no abort protection
        if not (is_finite_number(v) and v > 0):
            raise AuvExciteError(f"envelope {name} must be a finite number > 0, got {v!r}")
    model = build_model(plan.model, plan.vehicle, channels=plan.channels)
    lo, hi = model.prior_bounds()
    rng = np.random.default_rng(seed)
    thetas = np.vstack([model.theta_nominal, rng.uniform(lo, hi, size=(draws, lo.size))])
    y = simulate(model, plan.u, plan.sample_period, thetas).y  # [B, N, ny]
    y0 = np.asarray(model.outputs(model.x0, model.u0, model.theta_nominal), dtype=float)
    y = np.where(np.isfinite(y), y, np.inf)  # a draw that diverges leaves no envelope
    excursion = np.max(np.abs(y - y0), axis=(0, 1))
    rms = np.sqrt(np.mean(y[0] ** 2, axis=0))
    lam = factor * excursion + 6.0 * rms / snr
    # An output the plan does not move at all (by symmetry, say) has nothing to scale a limit
    # from, and a limit of 0 would abort on the first noisy sample: it gets none.
    return {
        n: float(v)
        for n, v in zip(model.output_names, lam, strict=True)
        if np.isfinite(v) and v > 0
    }


@dataclass(frozen=True)
class PlayerConfig:
    """Settings of the player.

    Parameters
    ----------
    plan : PlayPlan
        What to play.
    trial_id : str
        Name of the trial.
    rate_factor : float
        Playback speed relative to real time [-].
    require : tuple of str
        Nodes that must be alive before starting (``"sim"``, ``"identifier"``).
    wait_timeout : float
        Longest wait for them and for the first measurement [s].
    silence_timeout : float
        Longest gap between measurements before aborting [s of wall time].
    envelope : dict of str to float or None
        ``λ_j`` per output [output units]; None for :func:`default_envelope`; ``{}`` for no
        envelope check.
    envelope_samples : int
        Consecutive samples beyond the envelope that abort (noise robustness) [-].
    lead : float
        Vehicle time between the start announcement and the first command [s].
    key_vehicle : str or None
        Vehicle name of the key prefix (default: the plan's vehicle's name).
    zenoh : ZenohSettings
    spin : float
        Busy-wait margin before each deadline [s].
    """

    plan: PlayPlan
    trial_id: str
    rate_factor: float = 1.0
    require: tuple = ("sim",)
    wait_timeout: float = 30.0
    silence_timeout: float = 1.0
    envelope: dict | None = None
    envelope_samples: int = 2
    lead: float = 0.25
    key_vehicle: str | None = None
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    spin: float = 0.002

    def __post_init__(self):
        check_rate_factor(self.rate_factor)
        check_trial_id(self.trial_id)
        for name in ("silence_timeout", "wait_timeout"):
            v = getattr(self, name)
            if not (is_finite_number(v) and v > 0):
                raise AuvExciteError(f"{name} must be a finite time > 0 [s], got {v!r}")
        if self.envelope_samples < 1:
            raise AuvExciteError(f"envelope_samples must be >= 1, got {self.envelope_samples}")
        if not (is_finite_number(self.lead) and self.lead >= 0):
            raise AuvExciteError(f"lead must be a finite time >= 0 [s], got {self.lead!r}")
        if self.envelope:
            outputs = MODEL_KINDS[self.plan.model].output_names
            unknown = sorted(set(self.envelope) - set(outputs))
            if unknown:  # a typo would silently leave the run without envelope protection
                raise AuvExciteError(
                    f"envelope names unknown output(s) {unknown} of model "
                    f"{self.plan.model!r}; outputs are {list(outputs)}"
                )
            for name, lam in self.envelope.items():
                if not (is_finite_number(lam) and lam > 0):
                    raise AuvExciteError(
                        f"envelope of {name!r} must be a finite limit > 0 [output units], "
                        f"got {lam!r}"
                    )


@dataclass
class PlayerSummary:
    """What the player did; jitter and latency figures in [ms]."""

    exit_code: int = NodeExit.OK
    trial_id: str = ""
    event: str = ""
    reason: str = ""
    commands_sent: int = 0
    commands_clipped: int = 0
    measurements: int = 0
    other_trial_measurements: int = 0
    vehicle_source: str = ""
    measurement_gaps: int = 0
    refused: dict = field(default_factory=dict)
    dropped: int = 0
    lateness_ms: dict = field(default_factory=dict)
    period_error_ms: dict = field(default_factory=dict)
    latency_ms: dict = field(default_factory=dict)
    envelope: dict = field(default_factory=dict)


def _percentiles(a) -> dict:
    a = np.asarray(a, dtype=float)
    if a.size == 0:
        return {"n": 0}
    return {
        "n": int(a.size),
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(np.max(a)),
    }


class _Watcher(threading.Thread):
    """Owns the supervision state; sets ``halt`` with a reason on abort or stop."""

    def __init__(
        self, keys, inbox, live_inbox, refusals, envelope, y0, samples, timeout, stop, required
    ):
        super().__init__(name="player-watcher", daemon=True)
        self.keys, self.inbox, self.live_inbox = keys, inbox, live_inbox
        self.refusals, self.envelope, self.y0 = refusals, envelope, y0
        self.samples, self.timeout_ns, self.stop = samples, int(timeout * 1e9), stop
        self.required = set(required)
        self.halt = threading.Event()
        self.first_meas = threading.Event()
        self.finished = threading.Event()
        self.reason = ""
        self.armed = False  # silence and liveliness watched once the trial started
        self.trial_id = ""
        self.join_deadline_ns = 0  # the vehicle must report the trial's id by then
        self.joined = False  # the vehicle applies this player's commands (it echoes one)
        self.sent_stamps: set[int] = set()  # stamp_ns of every command sent (added by play)
        self.last_echo_ns = 0
        self.vehicle = None  # the source of the measurements taken (bound on the first)
        self.last_rx = 0
        self.beat_ns = time.monotonic_ns()
        self.count = 0
        self.other_trial = 0
        self.last_other_trial = ""
        self.breaches: dict[str, int] = {}
        self.last_cmd_seq = -1
        self.seqs = SequenceTracker()
        self.lat_cmd, self.lat_meas, self.lat_rt, self.lat_cmd_to_meas = [], [], [], []

    def _abort(self, reason: str) -> None:
        if not self.halt.is_set():
            self.reason = reason
            log.warning("player: aborting: %s", reason)
            self.halt.set()

    def run(self) -> None:
        try:
            self._supervise()
        except BaseException as exc:  # the supervisor itself failed: the trial stops
            log.exception("player: supervisor failed")
            self._abort(f"supervisor failed: {type(exc).__name__}: {exc}")
        finally:
            self.beat_ns = 0  # dead: the playing loop must not mistake it for alive

    def _supervise(self) -> None:
        while not self.finished.is_set():
            self.beat_ns = time.monotonic_ns()
            if self.stop.is_set():
                self._abort("player stopped by signal")
            for item in self.inbox.drain(1024) or [self.inbox.get(timeout=0.02)]:
                if item is not None:
                    self._measurement(item)
            while (live := self.live_inbox.get_nowait()) is not None:
                name = live.key.rpartition("/")[2]
                if live.payload == b"DELETE" and self.armed and name in self.required:
                    self._abort(f"required node {name!r}: liveliness lost ({live.key})")
            now = time.monotonic_ns()
            if self.armed and now - self.last_rx > self.timeout_ns:
                self._abort(
                    f"no measurement for more than {self.timeout_ns / 1e9:.3f} s (vehicle silent)"
                )
            if self.armed and not self.joined and now > self.join_deadline_ns:
                self._abort(
                    f"the vehicle did not join trial {self.trial_id!r}: no measurement "
                    f"applies this player's commands (they report trial "
                    f"{self.last_other_trial!r}; another trial may be running)"
                )
            if self.armed and self.joined and now - self.last_echo_ns > self.timeout_ns:
                self._abort(
                    f"the vehicle stopped applying this player's commands for more than "
                    f"{self.timeout_ns / 1e9:.3f} s (trial released or taken over)"
                )

    def _measurement(self, item) -> None:
        if self.vehicle is not None and item.source != self.vehicle:
            self.refusals.add(
                item.key, "source",
                f"measurement from {item.source or 'an unknown publisher'}; this player takes "
                f"the vehicle {self.vehicle or 'without source info'}",
            )  # fmt: skip
            return
        msg = self.refusals.decode(self.keys, item, expect="meas")
        if not isinstance(msg, Measurement):
            return
        if self.vehicle is None:
            self.vehicle = item.source
            log.info("player: taking measurements from %s", item.source or "an unknown source")
        self.last_rx = time.monotonic_ns()
        self.count += 1
        self.seqs.update((item.key, item.source), msg.seq)
        self.first_meas.set()
        if not self.armed:
            return
        if msg.trial_id != self.trial_id:
            self.other_trial += 1
            self.last_other_trial = msg.trial_id
            return
        if msg.cmd_stamp_ns in self.sent_stamps:  # it applies a command of this player
            self.joined = True
            self.last_echo_ns = self.last_rx
        elif not self.joined:
            self.last_other_trial = msg.trial_id
            return  # tagged with this trial id, applying someone else's command
        if msg.cmd_seq >= 0 and msg.cmd_seq != self.last_cmd_seq and msg.cmd_stamp_ns > 0:
            self.last_cmd_seq = msg.cmd_seq
            cmd_transit = msg.cmd_recv_ns - msg.cmd_stamp_ns
            meas_transit = item.recv_ns - msg.stamp_ns
            self.lat_cmd.append(cmd_transit / 1e6)
            self.lat_meas.append(meas_transit / 1e6)
            self.lat_rt.append((cmd_transit + meas_transit) / 1e6)
            self.lat_cmd_to_meas.append((item.recv_ns - msg.cmd_stamp_ns) / 1e6)
        for name, lam in self.envelope.items():
            if name not in msg.y:
                continue
            if abs(msg.y[name] - self.y0.get(name, 0.0)) > lam:
                self.breaches[name] = self.breaches.get(name, 0) + 1
                if self.breaches[name] >= self.samples:
                    self._abort(
                        f"envelope breached: |{name} - {self.y0.get(name, 0.0):.6g}| = "
                        f"{abs(msg.y[name] - self.y0.get(name, 0.0)):.6g} > {lam:.6g} "
                        f"for {self.samples} samples (t = {msg.t:.3f} s)"
                    )
            else:
                self.breaches[name] = 0


class _LiveInbox(Inbox):
    """Liveliness changes as items whose payload is ``b"PUT"`` or ``b"DELETE"``."""

    def callback(self, sample) -> None:
        try:
            kind = str(sample.kind).rpartition(".")[2].encode()
            self._put(Item(str(sample.key_expr), kind, time.time_ns()), bounded=False)
        except Exception:  # a callback must never raise into Zenoh
            with self._lock:
                self.dropped_by[("?", "callback")] += 1


def run_player(config: PlayerConfig, stop: threading.Event) -> PlayerSummary:
    """Play ``config.plan`` once; returns what happened (``exit_code`` 3 on an abort).

    Parameters
    ----------
    config : PlayerConfig
    stop : threading.Event
        Set by a signal handler to stop early (the trial is then aborted cleanly).
    """

    plan = config.plan
    model = build_model(plan.model, plan.vehicle, channels=plan.channels)
    prefer_the_worker()  # a flood of callbacks must not hold the GIL against the ticks
    keys = Keys(config.key_vehicle or model.vehicle.name)
    envelope = default_envelope(plan) if config.envelope is None else dict(config.envelope)
    y0 = dict(
        zip(
            model.output_names,
            np.asarray(model.outputs(model.x0, model.u0, model.theta_nominal)).tolist(),
            strict=True,
        )
    )
    neutral = dict(zip(plan.channels, model.u0.tolist(), strict=True))
    summary = PlayerSummary(trial_id=config.trial_id, envelope=envelope)
    refusals = Refusals("player")
    inbox, live_inbox = Inbox(ring_size=1024, keys=[keys.meas]), _LiveInbox()
    u = np.clip(plan.u, plan.lower, plan.upper)
    summary.commands_clipped = int(np.sum(np.any(u != plan.u, axis=1)))
    period_ns = int(round(plan.sample_period / config.rate_factor * 1e9))
    spin_ns = int(config.spin * 1e9)

    with session_scope(config.zenoh) as session:
        sub = session.declare_subscriber(keys.meas, inbox.callback)
        live_sub = session.liveliness().declare_subscriber(keys.nodes, live_inbox.callback)
        cmd_pub = SeqPublisher(session, keys.cmd, **publisher_options("cmd"))  # express, high

        # Trial announcements are rare and must arrive: block rather than drop when full.
        trial_pub = SeqPublisher(
            session, keys.trial, **publisher_options("trial"),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )  # fmt: skip
        started: list[bytes] = []  # the start payload, once announced

        def answer(query) -> None:  # on Zenoh's thread: reply with what is there, never raise
            try:
                if started:
                    query.reply(keys.trial, started[0])
            except Exception:
                log.exception("player: answering a trial query failed")

        queryable = session.declare_queryable(keys.trial, answer)
        token = session.liveliness().declare_token(keys.node("player"))
        watcher = _Watcher(
            keys, inbox, live_inbox, refusals, envelope, y0,
            config.envelope_samples, config.silence_timeout, stop, config.require,
        )  # fmt: skip
        watcher.start()
        beat_limit_ns = max(500_000_000, 10 * period_ns)

        def send_trial(event: str, n: int, reason: str = "") -> bytes:
            seq, stamp = trial_pub.stamp()
            return trial_pub.put(
                Trial(
                    seq, stamp, config.trial_id, event, plan.name, plan.profile_hash, plan.model,
                    plan.vehicle, list(plan.channels), list(plan.identified), plan.sample_period,
                    config.lead + plan.duration, config.lead, config.rate_factor, n, reason,
                    plan.design, plan.profile_text if event == "start" else "",
                )
            )  # fmt: skip

        def supervised() -> bool:
            """False (and the trial halted) when the supervisor is dead or stalled."""
            if watcher.halt.is_set():
                return False
            age = time.monotonic_ns() - watcher.beat_ns
            if not watcher.is_alive() or age > beat_limit_ns:
                watcher.reason = (
                    "supervisor died" if not watcher.is_alive() else
                    f"supervisor stalled for {age / 1e9:.3f} s"
                ) + "; the player does not play unsupervised"  # fmt: skip
                log.error("player: aborting: %s", watcher.reason)
                watcher.halt.set()
                return False
            return True

        def send_neutral(t: float) -> None:
            seq, stamp = cmd_pub.stamp()
            watcher.sent_stamps.add(stamp)
            cmd_pub.put(Command(seq, stamp, config.trial_id, t, neutral, True))

        try:
            missing = wait_for_nodes(session, keys, config.require, config.wait_timeout, stop)
            first_deadline = time.monotonic() + config.wait_timeout
            while not (missing or stop.is_set() or watcher.halt.is_set()):
                if watcher.first_meas.wait(0.05) or time.monotonic() > first_deadline:
                    break
            ready = not missing and watcher.first_meas.is_set()
            if stop.is_set() or watcher.halt.is_set() or not ready:
                if stop.is_set():  # SIGINT/SIGTERM while waiting: a clean stop, nothing played
                    code, why = NodeExit.OK, "stopped by signal before the trial started"
                elif watcher.halt.is_set():  # the supervisor failed before the trial
                    code, why = NodeExit.FAILED, watcher.reason
                elif missing:
                    code = NodeExit.NOT_READY
                    why = f"nodes not alive after {config.wait_timeout} s: {missing}"
                else:
                    code, why = NodeExit.NOT_READY, f"no measurement within {config.wait_timeout} s"
                summary.exit_code, summary.reason = code, why
                (log.info if code == NodeExit.OK else log.error)("player: %s", why)
                return summary
            # A full collection of the heap JAX and zenoh leave behind takes tens of ms:
            # move it out of the collector's reach before playing on deadlines.
            gc.collect()
            gc.freeze()
            lead_ns = int(config.lead / config.rate_factor * 1e9)
            watcher.trial_id = config.trial_id
            watcher.join_deadline_ns = (
                time.monotonic_ns() + lead_ns + max(int(config.silence_timeout * 1e9), 10**9)
            )
            started.append(send_trial("start", len(u)))
            watcher.last_rx = time.monotonic_ns()
            watcher.armed = True
            t0 = time.monotonic_ns() + lead_ns
            lateness, sent_at = [], []
            for k in range(len(u)):
                deadline = t0 + k * period_ns
                if not sleep_until(deadline, watcher.halt, spin_ns) or not supervised():
                    break
                woke = time.monotonic_ns()
                seq, stamp = cmd_pub.stamp()
                watcher.sent_stamps.add(stamp)  # before the put: the echo may come first
                cmd_pub.put(
                    Command(
                        seq, stamp, config.trial_id, k * plan.sample_period,
                        dict(zip(plan.channels, u[k].tolist(), strict=True)),
                    )
                )  # fmt: skip
                lateness.append((woke - deadline) / 1e6)
                sent_at.append(woke)
                summary.commands_sent += 1
            else:
                sleep_until(t0 + len(u) * period_ns, watcher.halt, spin_ns)
                supervised()
            t_end = summary.commands_sent * plan.sample_period
            if watcher.halt.is_set():
                for _ in range(3):
                    send_neutral(t_end)
                    time.sleep(min(0.05, period_ns / 1e9))
                summary.event, summary.reason = "aborted", watcher.reason
                send_trial("aborted", summary.commands_sent, watcher.reason)
                stopped = stop.is_set() and watcher.reason == "player stopped by signal"
                summary.exit_code = NodeExit.OK if stopped else NodeExit.ABORTED
            else:
                send_neutral(t_end)
                summary.event = "end"
                send_trial("end", summary.commands_sent)
            summary.lateness_ms = _percentiles(lateness)
            summary.period_error_ms = _percentiles(
                np.abs(np.diff(np.asarray(sent_at)) - period_ns) / 1e6
            )
        except Exception as exc:  # the player's own failure: stop the vehicle, exit 1
            log.exception("player: internal error")
            summary.exit_code = NodeExit.FAILED
            summary.event = "aborted" if started else ""
            summary.reason = f"internal error {type(exc).__name__}: {exc}"
            if started:
                try:
                    for _ in range(3):
                        send_neutral(summary.commands_sent * plan.sample_period)
                    send_trial("aborted", summary.commands_sent, summary.reason[:4096])
                except Exception:
                    log.exception("player: could not announce the abort")
        finally:
            started.clear()
            watcher.finished.set()
            watcher.join(timeout=2.0)
            undeclare(token, queryable, live_sub, sub)
    summary.measurements = watcher.count
    summary.other_trial_measurements = watcher.other_trial
    summary.vehicle_source = watcher.vehicle or ""
    summary.measurement_gaps = int(sum(watcher.seqs.gaps.values()))
    summary.latency_ms = {
        "cmd_transit": _percentiles(watcher.lat_cmd),
        "meas_transit": _percentiles(watcher.lat_meas),
        "round_trip_middleware": _percentiles(watcher.lat_rt),
        "cmd_to_meas": _percentiles(watcher.lat_cmd_to_meas),
    }
    summary.refused = refusals.as_dict()
    summary.dropped = inbox.dropped
    return summary
