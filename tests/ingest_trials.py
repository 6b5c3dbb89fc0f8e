"""Simulated trials written as ROS 2 bags by ``rosbags`` (a writer this project did not write).

The truth is integrated by ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-10), not by the
estimator's RK4, piecewise between the fin-feedback stamps (the fins move at those stamps
and hold between them). Each sensor samples at its own rate with its own jitter, stamps its
messages in ``header.stamp`` (the rudder's ``std_msgs/Float64`` has none: its log time is
its sample time) and is recorded a few milliseconds later (log time). Messages are written
in ROS frames: body FLU, world ENU, rudder in degrees with the opposite sign.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from scipy.integrate import solve_ivp

from auv_excite.core.jaxtools import jax, jnp
from auv_excite.ingest.frames import quaternion_from_euler, quaternion_from_ned_frd
from auv_excite.signals import random_aprbs, time_grid

T0_NS = 1_700_000_000_000_000_000  # an epoch time [ns]
FIN_TYPE = "auv_msgs/msg/FinState"
FIN_MSG = "std_msgs/Header header\nfloat64[4] angles_deg\nfloat64 thrust_n\n"
IMU_POSITION_FLU = (0.3, 0.0, 0.05)  # [m] accelerometer from the body origin, FLU

_MAPS = Path(__file__).resolve().parents[1] / "docs" / "maps"
SWAY_MAP = (_MAPS / "sway.toml").read_text(encoding="utf-8")  # the maps docs/ROS2_LOGS.md shows
SIXDOF_MAP = (_MAPS / "6dof.toml").read_text(encoding="utf-8")


def typestore():
    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg(FIN_MSG, FIN_TYPE))
    return ts


@dataclass
class Stream:
    """One sensor stream: sample times [s from the trial start] and log delays [s]."""

    topic: str
    msgtype: str
    t: np.ndarray
    delay: np.ndarray
    keep: np.ndarray
    values: dict = field(default_factory=dict)


@dataclass
class SimTrial:
    model: object
    theta: np.ndarray
    fin_t: np.ndarray  # every fin stamp (before drops) [s]
    fin_u: np.ndarray  # [K, m] SI
    streams: dict
    sigma: dict  # per output channel [SI]


def stamps(rng, period: float, duration: float, jitter: float, start: float = 0.0):
    """Nominal ``start + k period`` with uniform jitter of up to ``jitter`` [s]."""
    n = int(round(duration / period))
    t = start + period * np.arange(n) + rng.uniform(-jitter, jitter, n)
    return np.maximum(t, 0.0)


def true_outputs(model, theta, fin_t, fin_u, t_out, x0=None):
    """Outputs at ``t_out`` [s] with the input held from each fin stamp (solve_ivp)."""
    rhs = jax.jit(model.dynamics)
    obs = jax.jit(jax.vmap(model.outputs, (0, 0, None)))
    th = jnp.asarray(theta)
    ts, inverse = np.unique(t_out, return_inverse=True)
    xs = np.empty((ts.size, model.n_states))
    x = np.asarray(model.x0 if x0 is None else x0, dtype=float)
    edges = np.append(fin_t, max(ts[-1], fin_t[-1]) + 1.0)
    for i in range(fin_t.size):
        a, b = edges[i], edges[i + 1]
        if b <= a:
            continue
        sel = np.flatnonzero((ts >= a) & (ts < b))
        ui = jnp.asarray(fin_u[i])
        sol = solve_ivp(
            lambda _t, xx, ui=ui: np.asarray(rhs(jnp.asarray(xx), ui, th)),
            (a, b), x, t_eval=np.append(ts[sel], b), rtol=1e-10, atol=1e-12,
        )  # fmt: skip
        assert sol.success, sol.message
        xs[sel] = sol.y[:, :-1].T
        x = sol.y[:, -1]
    u_at = fin_u[np.searchsorted(fin_t, ts, side="right") - 1]
    y = np.asarray(obs(jnp.asarray(xs), jnp.asarray(u_at), th))
    return y[inverse.ravel()]


def sway_trial(
    model, rng, *, duration=60.0, lead=1.0, drop=0.05, fin_drop=0.0, jitter=2e-3, theta=None,
    snr=30.0, hold=0.5, uniform=False, x0=None,
) -> SimTrial:  # fmt: skip
    """DVL v at 5 Hz, IMU v̇ at 50 Hz, rudder feedback at 20 Hz (``uniform``: every stream
    on the 20 Hz grid, no jitter, no drops). ``drop`` is the fraction of sensor messages
    lost, ``fin_drop`` of fin-feedback messages: a lost feedback message at a switch leaves
    the switch time unknown to any estimator (the estimator reports such gaps). ``x0``: the
    state at the first stamp [SI] (default at rest)."""
    theta = model.theta_nominal if theta is None else np.asarray(theta, float)
    T = lead + duration
    if uniform:
        jitter, drop = 0.0, 0.0
    fin_t = stamps(rng, 0.05, T, jitter)
    fin_t[0] = 0.0
    k_lead = int(round(lead / 0.05))
    u = np.zeros((fin_t.size, 1))
    d = np.deg2rad(10.0)
    u[k_lead:] = random_aprbs(time_grid(duration, 0.05), -d, d, hold, channels=1, rng=rng)
    periods = {"/dvl/twist": 0.05 if uniform else 0.2, "/imu/data": 0.05 if uniform else 0.02}
    dvl_t = stamps(rng, periods["/dvl/twist"], T, jitter)
    imu_t = stamps(rng, periods["/imu/data"], T, jitter)
    if uniform:
        dvl_t, imu_t = fin_t.copy(), fin_t.copy()
    y = true_outputs(model, theta, fin_t, u, np.concatenate([dvl_t, imu_t]), x0=x0)
    y_dvl, y_imu = y[: dvl_t.size, 0], y[dvl_t.size :, 1]
    sigma = {"v": _rms(y_dvl) / snr, "vdot": _rms(y_imu) / snr}
    z_dvl = y_dvl + rng.normal(0.0, sigma["v"], y_dvl.size)
    z_imu = y_imu + rng.normal(0.0, sigma["vdot"], y_imu.size)

    def delays(n):
        return np.zeros(n) if uniform else rng.uniform(0.004, 0.007, n)

    def keep(n, fraction=drop):
        k = rng.random(n) >= fraction
        k[0] = True
        return k

    streams = {
        "/fins/rudder": Stream(
            "/fins/rudder", "std_msgs/msg/Float64", fin_t, np.zeros(fin_t.size),
            keep(fin_t.size, fin_drop), {"deg": -np.rad2deg(u[:, 0])},
        ),
        "/dvl/twist": Stream(
            "/dvl/twist", "geometry_msgs/msg/TwistStamped", dvl_t, delays(dvl_t.size),
            keep(dvl_t.size), {"v": z_dvl},
        ),
        "/imu/data": Stream(
            "/imu/data", "sensor_msgs/msg/Imu", imu_t, delays(imu_t.size), keep(imu_t.size),
            {"vdot": z_imu},
        ),
    }  # fmt: skip
    return SimTrial(model, theta, fin_t, u, streams, sigma)


def _rms(y):
    return float(np.sqrt(np.mean(np.asarray(y) ** 2)))


def sixdof_trial(model, profile_u, dt, rng, *, lead=1.0, drop=0.05, fin_drop=0.0, jitter=2e-3,
                 theta=None, sigma=None, psi0=0.0) -> SimTrial:  # fmt: skip
    """Odometry at 10 Hz (attitude ENU, body velocity FLU), IMU at 50 Hz (rates and specific
    force at :data:`IMU_POSITION_FLU`, FLU) and a custom fin message at 20 Hz; ``model``
    is the accelerometer 6-DOF model with the five inputs."""
    theta = model.theta_nominal if theta is None else np.asarray(theta, float)
    duration = profile_u.shape[0] * dt
    T = lead + duration
    fin_t = stamps(rng, dt, T, jitter)
    fin_t[0] = 0.0
    k_lead = int(round(lead / dt))
    u = np.tile(model.u0, (fin_t.size, 1))
    u[k_lead : k_lead + profile_u.shape[0]] = profile_u[: fin_t.size - k_lead]
    odom_t = stamps(rng, 0.1, T, jitter)
    imu_t = stamps(rng, 0.02, T, jitter)
    x0 = np.array(model.x0)
    x0[model.state_names.index("psi")] = psi0  # the heading at the start [rad]
    y = true_outputs(model, theta, fin_t, u, np.concatenate([odom_t, imu_t]), x0)
    y_odom, y_imu = y[: odom_t.size], y[odom_t.size :]
    names = model.output_names
    sigma = sigma or {
        **dict.fromkeys(("u", "v", "w"), 0.005),
        **dict.fromkeys(("p", "q", "r"), 0.002),
        **dict.fromkeys(("phi", "theta", "psi"), 0.002),
        **dict.fromkeys(("f_x", "f_y", "f_z"), 0.02),
    }
    noise = np.array([sigma[n] for n in names])
    z_odom = y_odom + rng.normal(0.0, 1.0, y_odom.shape) * noise
    z_imu = y_imu + rng.normal(0.0, 1.0, y_imu.shape) * noise

    def keep(n, fraction=drop):
        k = rng.random(n) >= fraction
        k[0] = True
        return k

    col = {n: i for i, n in enumerate(names)}
    streams = {
        "/fins/state": Stream(
            "/fins/state", FIN_TYPE, fin_t, rng.uniform(0.002, 0.004, fin_t.size),
            keep(fin_t.size, fin_drop), {"deg": np.rad2deg(u[:, :4]), "thrust": u[:, 4]},
        ),
        "/odom": Stream(
            "/odom", "nav_msgs/msg/Odometry", odom_t, rng.uniform(0.004, 0.007, odom_t.size),
            keep(odom_t.size),
            {"euler": z_odom[:, [col["phi"], col["theta"], col["psi"]]],
             "vel": z_odom[:, [col["u"], col["v"], col["w"]]]},
        ),
        "/imu/data": Stream(
            "/imu/data", "sensor_msgs/msg/Imu", imu_t, rng.uniform(0.004, 0.007, imu_t.size),
            keep(imu_t.size),
            {"rates": z_imu[:, [col["p"], col["q"], col["r"]]],
             "accel": z_imu[:, [col["f_x"], col["f_y"], col["f_z"]]]},
        ),
    }  # fmt: skip
    return SimTrial(model, theta, fin_t, u, streams, sigma)


def _flu(v):
    v = np.asarray(v, float)
    return v * np.array([1.0, -1.0, -1.0])


def _messages(ts, trial: SimTrial):
    """(log_ns, topic, msgtype, message) of every kept sample."""
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]
    Header = T["std_msgs/msg/Header"]
    V3 = T["geometry_msgs/msg/Vector3"]
    Q = T["geometry_msgs/msg/Quaternion"]

    def header(ns, frame):
        return Header(stamp=Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000)),
                      frame_id=frame)  # fmt: skip

    def vec(v):
        return V3(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    zero9 = np.zeros(9)
    out = []
    for s in trial.streams.values():
        stamp_ns = T0_NS + np.round(s.t * 1e9).astype(np.int64)
        log_ns = stamp_ns + np.round(s.delay * 1e9).astype(np.int64)
        for i in np.flatnonzero(s.keep):
            if s.msgtype == "std_msgs/msg/Float64":
                msg = T[s.msgtype](data=float(s.values["deg"][i]))
            elif s.msgtype == FIN_TYPE:
                msg = T[FIN_TYPE](
                    header=header(stamp_ns[i], "fins"),
                    angles_deg=np.asarray(s.values["deg"][i], dtype=np.float64),
                    thrust_n=float(s.values["thrust"][i]),
                )
            elif s.msgtype == "geometry_msgs/msg/TwistStamped":
                tw = T["geometry_msgs/msg/Twist"](
                    linear=vec(_flu([0.0, s.values["v"][i], 0.0])), angular=vec([0.0, 0.0, 0.0])
                )
                msg = T[s.msgtype](header=header(stamp_ns[i], "dvl_link"), twist=tw)
            elif s.msgtype == "sensor_msgs/msg/Imu":
                if "vdot" in s.values:  # sway: level, no rotation: f = (0, v̇, -g) FRD
                    acc, rates = _flu([0.0, s.values["vdot"][i], -9.81]), [0.0, 0.0, 0.0]
                else:
                    acc, rates = _flu(s.values["accel"][i]), _flu(s.values["rates"][i])
                msg = T[s.msgtype](
                    header=header(stamp_ns[i], "imu_link"),
                    orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
                    orientation_covariance=zero9.copy(),
                    angular_velocity=vec(rates),
                    angular_velocity_covariance=zero9.copy(),
                    linear_acceleration=vec(acc),
                    linear_acceleration_covariance=zero9.copy(),
                )
            elif s.msgtype == "nav_msgs/msg/Odometry":
                q = quaternion_from_ned_frd(quaternion_from_euler(s.values["euler"][i]), "enu")
                pose = T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                        orientation=Q(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
                    ),
                    covariance=np.zeros(36),
                )
                twist = T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](
                        linear=vec(_flu(s.values["vel"][i])), angular=vec([0.0, 0.0, 0.0])
                    ),
                    covariance=np.zeros(36),
                )
                msg = T[s.msgtype](
                    header=header(stamp_ns[i], "odom"), child_frame_id="base_link", pose=pose,
                    twist=twist,
                )  # fmt: skip
            else:
                raise AssertionError(s.msgtype)
            out.append((int(log_ns[i]), s.topic, s.msgtype, msg))
    out.sort(key=lambda m: m[0])
    return out


def write_bag(trial: SimTrial, path, *, storage: str = "mcap", version: int = 9) -> Path:
    """Write ``trial`` as a rosbag2 folder (``storage``: "mcap" or "sqlite3")."""
    ts = typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    path = Path(path)
    with Writer(path, version=version, storage_plugin=plugin) as w:
        conns = {}
        for log_ns, topic, msgtype, msg in _messages(ts, trial):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            w.write(conns[topic], log_ns, ts.serialize_cdr(msg, msgtype))
    return path


if __name__ == "__main__":  # python tests/ingest_trials.py OUT: a demo sway bag (60 s, seed 1)
    import sys

    from auv_excite.models import build_model

    out = write_bag(sway_trial(build_model("sway"), np.random.default_rng(1)), sys.argv[1])
    print(f"wrote {out}")
