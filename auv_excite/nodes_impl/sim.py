"""The simulated AUV node: integrates a model on its own fixed-step clock.

Per tick ``k`` (period ``dt / rate_factor`` of wall time, on absolute deadlines):

1. drain the inbox: the latest valid command is held (zero-order hold); a trial start
   puts the vehicle back at ``model.x0`` and restarts ``k`` and ``t`` from 0;
2. ``u_k`` = held command, clipped to the actuator limits and, if configured, moved at most
   ``rate_limit · dt`` from ``u_{k-1}``; clipped channels are listed in the message;
3. publish ``meas`` (``y_k = g(x_k, u_k)`` plus Gaussian noise, and ``u_k`` as fin
   feedback) and ``truth`` (``x_k``, ``y_k``; with the true parameters on the first sample
   of each trial);
4. ``x_{k+1} = RK4(x_k, u_k, dt)`` — exactly the discretisation the estimator uses.
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..contract import Command, Keys, Measurement, Trial, Truth
from ..errors import AuvExciteError
from ..zenoh_config import ZenohSettings, open_session
from .common import Inbox, NodeExit, Refusals, SeqPublisher, check_rate_factor, sleep_until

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

    def __post_init__(self):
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
        from ..models import MODEL_KINDS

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
    theta_true: dict = field(default_factory=dict)
    message: str = ""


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
    from ..noise import NoiseModel
    from ..simulation import simulate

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
    from ..models import build_model
    from ..simulation import make_stepper

    # The 6-DOF truth carries the NED position too, for the review's 3-D pose and path
    # (it feeds back into nothing: outputs and estimates are the same without it).
    model = build_model(
        config.model, config.vehicle, channels=config.channels, position=config.model == "6dof"
    )
    keys = Keys(config.key_vehicle or model.vehicle.name)
    theta = true_parameters(model, config.true_params, config.seed)
    noise_rng = np.random.default_rng(np.random.SeedSequence(config.seed).spawn(2)[1])
    sigma = np.array([config.sigma.get(n, 0.0) for n in model.output_names])
    step = make_stepper(model, config.dt)
    step(model.x0, model.u0, theta)  # compile before going live
    gc.collect()
    gc.freeze()  # keep the long-lived JAX heap out of the collector's pauses
    names_in, names_out, names_x = model.input_names, model.output_names, model.state_names
    lower, upper, u0 = model.input_lower, model.input_upper, model.u0
    max_du = None if config.rate_limit is None else config.rate_limit * config.dt
    summary = SimSummary(theta_true=dict(zip(model.parameter_names, theta.tolist(), strict=True)))
    refusals = Refusals("sim")
    inbox = Inbox(maxsize=50_000)
    period_ns = int(round(config.dt / config.rate_factor * 1e9))

    with open_session(config.zenoh) as session:
        subs = [
            session.declare_subscriber(keys.cmd, inbox.callback),
            session.declare_subscriber(keys.trial, inbox.callback),
        ]
        meas_pub = SeqPublisher(session, keys.meas)
        truth_pub = SeqPublisher(session, keys.truth)
        token = session.liveliness().declare_token(keys.node("sim"))
        x = np.array(model.x0, dtype=float)
        u_prev = u0.copy()
        held = u0.copy()
        held_cmd: tuple[int, int, int] = (-1, 0, 0)  # seq, stamp, receive time
        trial_id, k, send_theta = "", 0, True
        next_tick = time.monotonic_ns()
        try:
            while not stop.is_set():
                # 1. inputs
                while (item := inbox.get_nowait()) is not None:
                    msg = refusals.decode(keys, item)
                    if isinstance(msg, Command):
                        unknown = [c for c in msg.u if c not in names_in]
                        if unknown:
                            refusals.add(
                                item.key, "semantic",
                                f"command channels {unknown} are not inputs {list(names_in)}",
                            )  # fmt: skip
                            continue
                        for i, c in enumerate(names_in):
                            held[i] = msg.u.get(c, held[i])
                        held_cmd = (msg.seq, msg.stamp_ns, item.recv_ns)
                        summary.commands += 1
                    elif isinstance(msg, Trial) and msg.event == "start":
                        trial_id, k, send_theta = msg.trial_id, 0, True
                        x = np.array(model.x0, dtype=float)
                        u_prev = u0.copy()
                        summary.trials += 1
                        log.info("trial %s: vehicle reset to x0", trial_id)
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
                z = y + sigma * noise_rng.standard_normal(len(y))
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
                summary.ticks += 1
                if config.max_ticks is not None and summary.ticks >= config.max_ticks:
                    break
                next_tick += period_ns
                if time.monotonic_ns() > next_tick:
                    summary.late_ticks += 1
                sleep_until(next_tick, stop)
        finally:
            token.undeclare()
            for s in subs:
                s.undeclare()
    summary.refused = refusals.as_dict()
    summary.dropped = inbox.dropped
    return summary
