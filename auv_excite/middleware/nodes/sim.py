"""The simulated AUV node: integrates a model on its own fixed-step clock.

Per tick ``k`` (period ``dt / rate_factor`` of wall time, on absolute deadlines):

1. pull what arrived on ``trial``, then on ``cmd``, at most ``max_items_per_tick`` each
   whatever arrives (Zenoh keeps the newest ``ring_size`` samples per key in its own ring,
   with no Python callback per sample; ``dropped`` counts the pulls that found a ring
   full): the latest valid command is held (zero-order hold); a trial start puts the
   vehicle back at ``model.x0`` and restarts ``k`` and ``t`` from 0;
2. ``u_k`` = held command, clipped to the actuator limits and, if configured, moved at most
   ``rate_limit · dt`` from ``u_{k-1}``; clipped channels are listed in the message;
3. publish ``meas`` (``y_k = g(x_k, u_k)`` plus Gaussian noise, and ``u_k`` as fin
   feedback) and ``truth`` (``x_k``, ``y_k``; with the true parameters on the first sample
   of each trial);
4. ``x_{k+1} = RK4(x_k, u_k, dt)`` — exactly the discretisation the estimator uses.

One trial at a time. The session that published a trial's start owns it (Zenoh source
info): while it runs, a start for another trial, an end from another publisher, and
commands from any other publisher or for any other trial id are refused, counted (reason
``ownership``) and reported on ``errors``; a start without source info is refused (it
names no owner). The owner's ``end``/``aborted`` releases the trial once the vehicle has
sent the samples of the window it closes (the lead plus the commands sent: a vehicle that
runs behind the player still tags them), as does a player that
falls silent for ``command_timeout`` seconds (killed, cut off): the fins go to neutral,
no command is held (``cmd_seq`` -1) and the samples carry no trial id, so the vehicle never
holds a finished or dead player's last command. Commands that name a released trial are
refused afterwards, except the closing neutral commands from the owner of a trial its
``end`` or ``aborted`` released (a player sends one before its end, three before an
abort): the trial key is read first in a tick, so an end that arrives with them releases
the trial before they are read; they are counted as received and change nothing (the fins
are neutral already).
"""

from __future__ import annotations

import gc
import logging
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from auv_excite.core.errors import AuvExciteError
from auv_excite.middleware.contract import (
    Command,
    Keys,
    Measurement,
    Trial,
    Truth,
    publisher_options,
)
from auv_excite.middleware.nodes.common import (
    ErrorReporter,
    Item,
    NodeExit,
    Refusals,
    RingSubscription,
    SeqPublisher,
    check_rate_factor,
    is_finite_number,
    prefer_the_worker,
    sleep_until,
)
from auv_excite.middleware.zenoh_config import ZenohSettings, session_scope, undeclare
from auv_excite.models import MODEL_KINDS, build_model
from auv_excite.models.current import CurrentDrift, current_ned
from auv_excite.models.noise import NoiseModel
from auv_excite.models.process_noise import (
    FORCE_NAMES,
    ForceProcess,
    ProcessNoise,
    make_forced_stepper,
)
from auv_excite.models.simulation import make_stepper, simulate

__all__ = ["SimConfig", "SimSummary", "run_sim", "true_parameters", "noise_sigma_for_profile"]

log = logging.getLogger("auv_excite.nodes.sim")


@dataclass(frozen=True)
class SimConfig:
    """Settings of the simulated vehicle.

    Parameters
    ----------
    model : str
        Model kind, ``"sway"`` or ``"6dof"``.
    vehicle : str
        Vehicle name or TOML path.
    channels : tuple of str or None
        Input channels (default: the model's default set).
    dt : float
        Integration and measurement period [s] (0.05 s in MODEL.md).
    rate_factor : float
        Speed relative to real time [-]; 4 runs four vehicle seconds per wall second.
    sigma : dict of str to float
        Measurement noise standard deviation per output [output units]; missing outputs
        are noise-free.
    true_params : str
        ``"nominal"`` or ``"prior"`` (drawn uniformly from the prior box with ``seed``).
    seed : int
        Seed of the parameter draw and of the noise.
    rate_limit : float or None
        Largest actuator rate [rad/s] (or [N/s] for thrust); None for none.
    key_vehicle : str or None
        Vehicle name used in the key prefix (default: the loaded vehicle's name).
    zenoh : ZenohSettings
        Network settings.
    max_ticks : int or None
        Stop after this many ticks (tests); None to run until stopped.
    command_timeout : float
        Longest wall time without a command from a running trial's player before the fins
        go neutral and the trial is released [s] (counted from the first command's due
        time, ``lead / rate_factor`` after the start).
    max_items_per_tick : int
        Most payloads handled per key and tick [-]; the rest wait for the next tick.
        Another publisher's payloads during a trial cost a source comparison each, so
        the work per tick follows what arrives; the bound is there for a backlog.
    ring_size : int
        Payloads kept per key before the oldest are dropped [-]. Zenoh's ring is shared
        by every publisher of the key, so a flood can push out the player's commands:
        8192 holds about a quarter of a second of a flood of 31 000 payloads per second
        and key (``tests/rogue_peer.py`` on this project's 2-core test machine) across a
        stalled tick.
    process_noise : ProcessNoise or None
        Band-limited random forces on the vehicle
        (:mod:`auv_excite.models.process_noise`), drawn from their own stream of ``seed``;
        a ``ratio`` is that of the process-induced to the measurement output variance of
        ``sigma`` over 60 s (the shipped designs' length). Default none.
    sensor_bias : dict of str to float
        Constant offset of each named output's sensor [output units], added to every
        measurement (not to the truth); default none.
    initial_state : dict of str to float
        Where the vehicle starts, at power-on and at every trial start [SI]; states not
        named start from the model's ``x0`` (rest, or trim for the 6-DOF model).
    current : tuple of float or None
        A constant ocean current the vehicle moves in [m/s]: NED (N, E, D) or one value per
        component of the model's ``current_components`` (:mod:`auv_excite.models.current`);
        the measured velocities are over ground. None: still water.
    current_drift : CurrentDrift or None
        The current wanders about ``current`` (still water when None) as a first-order
        Gauss–Markov process per horizontal component, drawn from its own stream of
        ``seed`` and held over each step (:class:`~auv_excite.models.current.CurrentDrift`);
        default none (a constant current).
    """

    model: str = "sway"
    vehicle: str = "hydrolab300"
    channels: tuple | None = None
    dt: float = 0.05
    rate_factor: float = 1.0
    sigma: dict = field(default_factory=dict)
    true_params: str = "nominal"
    seed: int = 0
    rate_limit: float | None = None
    key_vehicle: str | None = None
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    max_ticks: int | None = None
    command_timeout: float = 1.0
    max_items_per_tick: int = 8192
    ring_size: int = 8192
    process_noise: ProcessNoise | None = None
    sensor_bias: dict = field(default_factory=dict)
    initial_state: dict = field(default_factory=dict)
    current: tuple | None = None
    current_drift: CurrentDrift | None = None

    def __post_init__(self):
        if not (is_finite_number(self.command_timeout) and self.command_timeout > 0):
            raise AuvExciteError(
                f"command_timeout must be a finite time > 0 [s], got {self.command_timeout!r}"
            )
        for name in ("max_items_per_tick", "ring_size"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise AuvExciteError(f"{name} must be an integer >= 1, got {v!r}")
        if not (np.isfinite(self.dt) and 1e-4 <= self.dt <= 10):
            raise AuvExciteError(f"sim dt must be in [1e-4, 10] s, got {self.dt}")
        check_rate_factor(self.rate_factor)
        if self.true_params not in ("nominal", "prior"):
            raise AuvExciteError(
                f"true_params must be 'nominal' or 'prior', got {self.true_params!r}"
            )
        if self.rate_limit is not None and not self.rate_limit > 0:
            raise AuvExciteError(f"rate_limit must be > 0 [rad/s] or None, got {self.rate_limit}")
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0):
            raise AuvExciteError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.max_ticks is not None and not (
            isinstance(self.max_ticks, int) and self.max_ticks >= 1
        ):
            raise AuvExciteError(
                f"max_ticks must be an integer >= 1 or None, got {self.max_ticks!r}"
            )

        if self.model not in MODEL_KINDS:
            raise AuvExciteError(f"model must be one of {sorted(MODEL_KINDS)}, got {self.model!r}")
        outputs = MODEL_KINDS[self.model].output_names
        unknown = sorted(set(self.sigma) - set(outputs))
        if unknown:  # a typo would silently leave that output noise-free
            raise AuvExciteError(
                f"noise sigma names unknown output(s) {unknown} of model {self.model!r}; "
                f"outputs are {list(outputs)}"
            )
        for name, s in self.sigma.items():
            if not (np.isfinite(s) and s >= 0):
                raise AuvExciteError(f"noise sigma of {name!r} must be finite and >= 0, got {s}")
        pn = self.process_noise
        if pn is not None and pn.ratio > 0 and not all(self.sigma.get(n, 0) > 0 for n in outputs):
            raise AuvExciteError(
                f"process noise ratio {pn.ratio}: a ratio to the measurement variance needs a "
                f"noise sigma > 0 for every output {list(outputs)}"
            )
        unknown = sorted(set(self.sensor_bias) - set(outputs))
        if unknown:
            raise AuvExciteError(
                f"sensor bias names unknown output(s) {unknown} of model {self.model!r}; "
                f"outputs are {list(outputs)}"
            )
        for what, table in (
            ("sensor bias", self.sensor_bias),
            ("initial state", self.initial_state),
        ):
            bad = {n: v for n, v in table.items() if not is_finite_number(v)}
            if bad:
                raise AuvExciteError(f"{what} values must be finite numbers, got {bad}")
        if self.current is not None:
            comps = MODEL_KINDS[self.model].current_components
            values = tuple(self.current) if isinstance(self.current, (tuple, list)) else ()
            if len(values) not in (3, len(comps)) or not all(map(is_finite_number, values)):
                raise AuvExciteError(
                    f"current must be {len(comps)} finite number(s) {list(comps)} or NED "
                    f"(N, E, D) [m/s] for model {self.model!r}, got {self.current!r}"
                )
            object.__setattr__(self, "current", tuple(float(c) for c in values))
        if self.current_drift is not None and not isinstance(self.current_drift, CurrentDrift):
            raise AuvExciteError(
                f"current_drift must be a CurrentDrift or None, got {self.current_drift!r}"
            )


@dataclass
class SimSummary:
    """What the simulator did (printed as its exit summary)."""

    exit_code: int = NodeExit.OK
    ticks: int = 0
    trials: int = 0
    commands: int = 0
    clipped_samples: int = 0
    refused: dict = field(default_factory=dict)
    dropped: int = 0
    late_ticks: int = 0
    refused_starts: int = 0
    command_timeouts: int = 0
    reports: dict = field(default_factory=dict)
    theta_true: dict = field(default_factory=dict)
    message: str = ""


#: Longest lead before a trial's first command the simulator waits for [s, vehicle time].
_MAX_LEAD = 60.0


@dataclass
class _Owned:
    """The running trial and who owns it."""

    trial_id: str
    zid: str  # the Zenoh id of the session that started it ('' if its start had none)
    due_ns: int  # monotonic time by which the next command from the owner is due
    k_stop: int | None = None  # ended: the first sample past its data window
    ended: str = ""  # the owner's end event ("end" or "aborted"), once it came


def true_parameters(model, mode: str, seed: int) -> np.ndarray:
    """The hidden parameter set [SI]: nominal, or uniform in the prior box.

    Parameters
    ----------
    model : Model
    mode : str
        ``"nominal"`` or ``"prior"``.
    seed : int
        Seed of the draw (its own stream, independent of the noise).
    """
    if mode == "nominal":
        return model.theta_nominal
    lo, hi = model.prior_bounds()
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[0])
    return rng.uniform(lo, hi)


def noise_sigma_for_profile(model, profile_u, dt: float, theta, snr: float) -> dict:
    """Noise standard deviation per output: RMS of the noise-free response to the profile
    divided by ``snr`` (the definition of ``noise.NoiseModel``, CORE_API.md).

    Parameters
    ----------
    profile_u : array [N, m]
        The profile's inputs [SI].
    dt : float
        Sample period [s].
    theta : array [p]
        Parameters to simulate with [SI].
    snr : float
        Signal-to-noise ratio (RMS amplitude ratio) [-], > 0.
    """

    traj = simulate(model, profile_u, dt, theta)
    sigma = np.asarray(NoiseModel(snr=snr).sigma(traj.y), dtype=float)
    return {n: float(s) for n, s in zip(model.output_names, sigma, strict=True)}


def run_sim(config: SimConfig, stop: threading.Event) -> SimSummary:
    """Run the simulated vehicle until ``stop`` is set (or ``max_ticks``).

    Parameters
    ----------
    config : SimConfig
    stop : threading.Event
        Set by a signal handler or a test to end the run cleanly.
    """

    # The 6-DOF truth carries the NED position too, for the review's 3-D pose and path
    # (it feeds back into nothing: outputs and estimates are the same without it).
    model = build_model(
        config.model, config.vehicle, channels=config.channels, position=config.model == "6dof"
    )
    prefer_the_worker()  # a flood of callbacks must not hold the GIL against the ticks
    keys = Keys(config.key_vehicle or model.vehicle.name)
    theta = true_parameters(model, config.true_params, config.seed)
    noise_rng = np.random.default_rng(np.random.SeedSequence(config.seed).spawn(2)[1])
    sigma = np.array([config.sigma.get(n, 0.0) for n in model.output_names])
    bias = np.array([config.sensor_bias.get(n, 0.0) for n in model.output_names])
    unknown = sorted(set(config.initial_state) - set(model.state_names))
    if unknown:  # the state names are the built model's (the 6-DOF's include position)
        raise AuvExciteError(
            f"initial state names unknown state(s) {unknown} of model {config.model!r}; "
            f"states are {list(model.state_names)}"
        )
    x_start = np.array(model.x0, dtype=float)
    for name, value in config.initial_state.items():
        x_start[model.state_names.index(name)] = value
    drift = config.current_drift if config.current_drift and config.current_drift.active else None
    current = config.current
    if drift is not None:  # the current of each step, from a fourth stream of the seed
        mean = np.zeros(3) if current is None else current_ned(model, current)
        current = tuple(mean)
        flow = drift.process(mean, config.dt, np.random.SeedSequence(config.seed).spawn(4)[3])
        log.info("sim: current drifting about %s m/s NED, std %g m/s, tau %g s",
                 np.round(mean, 4).tolist(), drift.std, drift.time_constant)  # fmt: skip
    steady = make_stepper(model, config.dt, current=current)
    steady(model.x0, model.u0, theta)  # compile before going live

    def step(x, u, theta):
        return steady(x, u, theta) if drift is None else steady(x, u, theta, current=flow.next())

    pn = config.process_noise
    if pn is not None and pn.active:  # the forces from a third stream of the seed
        q = pn.force_std(model, config.dt, theta, sigma, int(round(60.0 / config.dt)))
        forces = ForceProcess(model, config.dt, q, pn.cutoff,
                              np.random.SeedSequence(config.seed).spawn(3)[2])  # fmt: skip
        forced = make_forced_stepper(model, config.dt, current=current)

        def step(x, u, theta):
            c = None if drift is None else flow.next()
            return forced(x, u, forces.next(), theta, current=c)

        log.info("sim: process noise, Y_w std %.4g N, corner %g rad/s", q, pn.cutoff)
        forced(model.x0, model.u0, np.zeros(len(FORCE_NAMES[model.kind])), theta)  # compile
    gc.collect()
    gc.freeze()  # keep the long-lived JAX heap out of the collector's pauses
    names_in, names_out, names_x = model.input_names, model.output_names, model.state_names
    lower, upper, u0 = model.input_lower, model.input_upper, model.u0
    max_du = None if config.rate_limit is None else config.rate_limit * config.dt
    summary = SimSummary(theta_true=dict(zip(model.parameter_names, theta.tolist(), strict=True)))
    refusals = Refusals("sim")
    period_ns = int(round(config.dt / config.rate_factor * 1e9))
    timeout_ns = int(config.command_timeout * 1e9)

    with session_scope(config.zenoh) as session:
        # trial first: a start is handled before the commands pulled in the same tick
        subs = [
            RingSubscription(session, keys.trial, config.ring_size),
            RingSubscription(session, keys.cmd, config.ring_size),
        ]
        meas_pub = SeqPublisher(session, keys.meas, **publisher_options("meas"))
        truth_pub = SeqPublisher(session, keys.truth, **publisher_options("truth"))
        reporter = ErrorReporter(session, keys, "sim")
        token = session.liveliness().declare_token(keys.node("sim"))
        x = x_start.copy()
        u_prev = u0.copy()
        held = u0.copy()
        held_cmd: tuple[int, int, int] = (-1, 0, 0)  # seq, stamp, receive time
        trial_id, k, send_theta = "", 0, True
        owned: _Owned | None = None
        # trials that ended -> the zid whose closing neutral commands are taken ("": none)
        released: dict[str, str] = {}

        def release(why: str) -> None:
            """End the running trial: fins neutral, no command held, samples untagged."""
            nonlocal owned, held, held_cmd, trial_id
            log.info("trial %s: %s", owned.trial_id, why)
            released[owned.trial_id] = owned.zid if why in ("end", "aborted") else ""
            owned = None
            held = u0.copy()
            held_cmd = (-1, 0, 0)
            trial_id = ""

        def refuse(item: Item, detail) -> None:
            refusals.add(item.key, "ownership", detail)
            reporter.report(item.key, "ownership", detail, item.payload)

        foreign_decodes = [0]  # payloads of other publishers decoded in this tick

        def handle(item: Item) -> None:
            nonlocal trial_id, k, send_theta, x, u_prev, owned, held_cmd, held
            if owned is not None and owned.zid and item.zid != owned.zid:
                # While a trial runs nothing another publisher sends on cmd or trial can be
                # accepted: refused on the source alone, a flood costs a comparison each.
                # A few a tick are decoded, so that a start for another trial is named.
                foreign_decodes[0] += 1
                if item.key == keys.trial and foreign_decodes[0] <= 64:
                    msg = refusals.decode(keys, item)
                    if isinstance(msg, Trial) and msg.event == "start":
                        summary.refused_starts += 1
                        refuse(item, lambda: f"start of trial {msg.trial_id!r} refused: trial "
                               f"{owned.trial_id!r} runs (one trial at a time)")  # fmt: skip
                        return
                    if msg is None:
                        return  # refused as malformed already
                refuse(item, lambda: f"{item.key.rpartition('/')[2]} from "
                       f"{item.source or 'an unknown publisher'}, not from the player of "
                       f"trial {owned.trial_id!r}")  # fmt: skip
                return
            msg = refusals.decode(keys, item)
            if isinstance(msg, Command):
                if owned is not None and msg.trial_id != owned.trial_id:
                    refuse(item, f"command for trial {msg.trial_id!r} while trial "
                           f"{owned.trial_id!r} runs")  # fmt: skip
                    return
                unknown = [c for c in msg.u if c not in names_in]
                if unknown:
                    refusals.add(
                        item.key, "semantic",
                        f"command channels {unknown} are not inputs {list(names_in)}",
                    )  # fmt: skip
                    return
                if owned is None and msg.trial_id in released:
                    if msg.neutral and item.zid and item.zid == released[msg.trial_id]:
                        summary.commands += 1  # the owner's closing neutral, after its end
                        return
                    refuse(item, f"command for trial {msg.trial_id!r}, which has ended")
                    return
                for i, c in enumerate(names_in):
                    held[i] = msg.u.get(c, held[i])
                held_cmd = (msg.seq, msg.stamp_ns, item.recv_ns)
                summary.commands += 1
                if owned is not None:
                    owned.due_ns = time.monotonic_ns() + timeout_ns
            elif isinstance(msg, Trial) and msg.event == "start":
                if owned is not None:
                    if msg.trial_id == owned.trial_id and item.zid == owned.zid:
                        return  # the owner announcing its trial again
                    summary.refused_starts += 1
                    refuse(item, f"start of trial {msg.trial_id!r} refused: trial "
                           f"{owned.trial_id!r} runs (one trial at a time)")  # fmt: skip
                    return
                if not item.zid:
                    refuse(item, f"start of trial {msg.trial_id!r} without Zenoh source info "
                           "refused: a trial's owner is the session that starts it, so a "
                           "start must name it (every auv-excite publisher does)")  # fmt: skip
                    return
                # the first command is due after the lead (capped: a hostile lead of 1e300 s
                # must not keep the trial from ever timing out)
                lead = min(msg.lead, msg.duration, _MAX_LEAD)
                lead_ns = int(lead / max(msg.rate_factor, 1e-3) * 1e9)
                owned = _Owned(msg.trial_id, item.zid, time.monotonic_ns() + lead_ns + timeout_ns)
                released.pop(msg.trial_id, None)
                trial_id, k, send_theta = msg.trial_id, 0, True
                x = x_start.copy()
                u_prev = u0.copy()
                summary.trials += 1
                log.info("trial %s: vehicle reset to its initial state", trial_id)
            elif isinstance(msg, Trial) and owned is not None:  # end or aborted
                if msg.trial_id != owned.trial_id or (owned.zid and item.zid != owned.zid):
                    refuse(item, f"{msg.event} of trial {msg.trial_id!r} from "
                           f"{item.source or 'an unknown publisher'} refused: trial "
                           f"{owned.trial_id!r} is owned by another player")  # fmt: skip
                    return
                # The window is the lead plus the commands sent: a vehicle behind the player
                # (a loaded machine) still tags the window's last samples, then lets go.
                t_stop = min(msg.lead, msg.duration, _MAX_LEAD) + msg.n_commands * msg.sample_period
                k_stop = math.ceil(round(t_stop / config.dt, 9))
                if k >= k_stop:
                    release(msg.event)
                else:
                    owned.k_stop, owned.ended = k_stop, msg.event

        next_tick = time.monotonic_ns()
        try:
            while not stop.is_set():
                # 1. inputs: a bounded amount of work whatever arrives
                foreign_decodes[0] = 0
                for sub in subs:
                    # during a trial another publisher's payloads are refused unread (the
                    # first few on trial are read to name what they were: handle() does)
                    skip = None
                    if owned is not None and owned.zid:
                        zid, budget = owned.zid, [64 if sub.key == keys.trial else 0]

                        def skip(source, zid=zid, budget=budget):
                            if source.partition(":")[0] == zid:
                                return False
                            budget[0] -= 1
                            return budget[0] < 0

                    items, skipped = sub.pull(config.max_items_per_tick, skip)
                    if skipped:
                        refusals.add(sub.key, "ownership", lambda: "payloads from publishers "
                                     "other than the trial's player, refused unread")  # fmt: skip
                        refusals.counts[(sub.key, "ownership")] += skipped - 1
                    for item in items:
                        try:
                            handle(item)
                        except Exception as exc:  # one bad message: count it, keep the vehicle
                            log.exception("sim: handling a payload on %s failed", item.key)
                            refusals.add(item.key, "internal", f"{type(exc).__name__}: {exc}")
                if owned is not None and time.monotonic_ns() > owned.due_ns:
                    detail = (
                        f"trial {owned.trial_id!r}: no command from its player for "
                        f"{config.command_timeout:g} s; fins neutral, trial released"
                    )
                    log.warning("sim: %s", detail)
                    reporter.report(keys.cmd, "timeout", detail)
                    summary.command_timeouts += 1
                    release("released (command timeout)")
                # 2. actuators
                u = np.clip(held, lower, upper)
                clipped = u != held
                if max_du is not None:
                    limited = np.clip(u, u_prev - max_du, u_prev + max_du)
                    clipped |= limited != u
                    u = limited
                # 3. outputs
                x_next, y = step(x, u, theta)
                if not (np.all(np.isfinite(x_next)) and np.all(np.isfinite(y))):
                    summary.exit_code = NodeExit.DIVERGED
                    summary.message = f"state left the finite numbers at k={k} (trial {trial_id!r})"
                    log.error("sim: %s", summary.message)
                    break
                z = y + bias + sigma * noise_rng.standard_normal(len(y))
                t = k * config.dt
                seq, stamp = meas_pub.stamp()
                meas_pub.put(
                    Measurement(
                        seq, stamp, trial_id, k, t, config.dt,
                        dict(zip(names_out, z.tolist(), strict=True)),
                        dict(zip(names_in, u.tolist(), strict=True)),
                        [c for c, f in zip(names_in, clipped, strict=True) if f],
                        *held_cmd,
                    )
                )  # fmt: skip
                seq, stamp = truth_pub.stamp()
                truth_pub.put(
                    Truth(
                        seq, stamp, trial_id, k, t,
                        dict(zip(names_x, x.tolist(), strict=True)),
                        dict(zip(names_out, y.tolist(), strict=True)),
                        summary.theta_true if send_theta else None,
                        dict(zip(names_out, sigma.tolist(), strict=True)) if send_theta else None,
                    )
                )  # fmt: skip
                send_theta = False
                summary.clipped_samples += bool(clipped.any())
                # 4. state
                x, u_prev = x_next, u
                k += 1
                if owned is not None and owned.k_stop is not None and k >= owned.k_stop:
                    release(owned.ended)
                summary.ticks += 1
                if config.max_ticks is not None and summary.ticks >= config.max_ticks:
                    break
                next_tick += period_ns
                if time.monotonic_ns() > next_tick:
                    summary.late_ticks += 1
                sleep_until(next_tick, stop)
        except Exception as exc:  # the node's own failure: say so, exit 1
            log.exception("sim: internal error")
            summary.exit_code = NodeExit.FAILED
            summary.message = f"internal error {type(exc).__name__}: {exc}"
        finally:
            undeclare(token, *subs)
    summary.refused = refusals.as_dict()
    summary.dropped = sum(sub.full_pulls for sub in subs)
    summary.reports = {"sent": reporter.sent, "suppressed": reporter.suppressed}
    return summary
