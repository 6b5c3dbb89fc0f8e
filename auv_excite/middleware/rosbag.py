"""A trial's MCAP log as a rosbag2 folder (MCAP storage, CDR), for ROS 2 tools.

``auv-excite replay LOG.mcap --export-ros2 OUT_DIR`` writes, through ``rosbags`` (the
optional ``[ros]`` extra):

- every contract message on its own key as a typed message of the package
  ``auv_excite_msgs`` (definitions in :data:`MESSAGE_DEFINITIONS`, carried in the bag's
  schema records, so ``ros2 bag info`` and any reader decode them without this package):
  maps such as ``y`` are parallel ``<name>_names`` / ``<name>_values`` arrays, a missing map
  (a truth without ``theta``) has ``has_<name> = false``, the trial's design metadata is
  ``design_json``; ``header.stamp`` is the publisher's ``stamp_ns``;
- standard types where they fit: the fin commands and the fins as applied as
  ``sensor_msgs/msg/JointState`` (``<prefix>/fins/cmd``, ``<prefix>/fins/applied``; position
  [rad], thrust as effort [N]), and the 6-DOF true state as ``nav_msgs/msg/Odometry``
  (``<prefix>/odom``) in ROS frames (REP 103: ``map`` ENU, ``base_link`` FLU; twist in
  ``base_link``).

Every message is written at its receive time (the MCAP ``log_time``). ``python -m pytest
tests/test_rosbag_export.py`` reads the folder back with rosbags' own reader and CDR and
compares every message with the JSON log's.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from auv_excite.core.errors import AuvExciteError
from auv_excite.ingest.frames import quaternion_from_euler, quaternion_from_ned_frd
from auv_excite.middleware.contract import (
    Command,
    ErrorReport,
    Estimate,
    Measurement,
    Trial,
    Truth,
)
from auv_excite.middleware.recording import LogContents
from auv_excite.middleware.ros2 import header as _header

__all__ = ["MESSAGE_DEFINITIONS", "export_ros2", "RosbagExportError"]

_HEADER = "std_msgs/Header header  # stamp: the publisher's stamp_ns\nuint64 seq\n"

#: The ``auv_excite_msgs`` definitions (ROS 2 .msg syntax) of the contract's messages.
MESSAGE_DEFINITIONS = {
    "auv_excite_msgs/msg/Command": _HEADER
    + "string trial_id\nfloat64 t\nstring[] u_names\nfloat64[] u_values\nbool neutral\n",
    "auv_excite_msgs/msg/Measurement": _HEADER
    + "string trial_id\nuint64 k\nfloat64 t\nfloat64 dt\nstring[] y_names\nfloat64[] y_values\n"
    "string[] u_applied_names\nfloat64[] u_applied_values\nstring[] clipped\nint64 cmd_seq\n"
    "uint64 cmd_stamp_ns\nuint64 cmd_recv_ns\n",
    "auv_excite_msgs/msg/Truth": _HEADER
    + "string trial_id\nuint64 k\nfloat64 t\nstring[] x_names\nfloat64[] x_values\n"
    "string[] y_names\nfloat64[] y_values\nbool has_theta\nstring[] theta_names\n"
    "float64[] theta_values\nbool has_sigma\nstring[] sigma_names\nfloat64[] sigma_values\n",
    "auv_excite_msgs/msg/Trial": _HEADER
    + "string trial_id\nstring event\nstring profile_name\nstring profile_hash\nstring model\n"
    "string vehicle\nstring[] channels\nstring[] identified\nfloat64 sample_period\n"
    "float64 duration\nfloat64 lead\nfloat64 rate_factor\nuint64 n_commands\nstring reason\n"
    "string design_json\nstring profile\n",
    "auv_excite_msgs/msg/ParameterEstimate": "string name\nfloat64 estimate\nbool has_crlb_std\n"
    "float64 crlb_std\n",
    "auv_excite_msgs/msg/Estimate": _HEADER
    + "string trial_id\nbool final\nfloat64 t_start\nfloat64 t_end\nuint64 n_samples\n"
    "auv_excite_msgs/ParameterEstimate[] parameters\nbool converged\nstring message\n"
    "string source\n",
    "auv_excite_msgs/msg/ErrorReport": _HEADER
    + "string node\nstring key\nstring reason\nstring detail\nstring payload_b64\n"
    "uint64 payload_len\n",
}
_TYPE_OF = {
    Command: "Command",
    Measurement: "Measurement",
    Truth: "Truth",
    Trial: "Trial",
    Estimate: "Estimate",
    ErrorReport: "ErrorReport",
}
_POSE = ("x", "y", "z", "phi", "theta", "psi")
_TWIST = ("u", "v", "w", "p", "q", "r")


class RosbagExportError(AuvExciteError):
    """The rosbag2 folder cannot be written (it exists, or rosbags is missing)."""


def _typestore():
    try:  # the optional [ros] extra: only an export needs it
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError:
        raise RosbagExportError(
            "--export-ros2 needs rosbags: pip install 'auv-excite[ros]'"
        ) from None
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name, text in MESSAGE_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def _named(table) -> tuple[list[str], np.ndarray]:
    items = list((table or {}).items())
    return [k for k, _ in items], np.array([float(v) for _, v in items], dtype=np.float64)


def _typed(store, msg):
    """The ``auv_excite_msgs`` message of a contract message."""
    kind = _TYPE_OF[type(msg)]
    cls = store.types[f"auv_excite_msgs/msg/{kind}"]
    common = {"header": _header(store, msg.stamp_ns), "seq": int(msg.seq)}
    if isinstance(msg, Command):
        names, values = _named(msg.u)
        return cls(**common, trial_id=msg.trial_id, t=float(msg.t), u_names=names,
                   u_values=values, neutral=bool(msg.neutral))  # fmt: skip
    if isinstance(msg, Measurement):
        yn, yv = _named(msg.y)
        un, uv = _named(msg.u_applied)
        return cls(**common, trial_id=msg.trial_id, k=int(msg.k), t=float(msg.t),
                   dt=float(msg.dt), y_names=yn, y_values=yv, u_applied_names=un,
                   u_applied_values=uv, clipped=list(msg.clipped),
                   cmd_seq=int(msg.cmd_seq), cmd_stamp_ns=int(msg.cmd_stamp_ns),
                   cmd_recv_ns=int(msg.cmd_recv_ns))  # fmt: skip
    if isinstance(msg, Truth):
        xn, xv = _named(msg.x)
        yn, yv = _named(msg.y)
        tn, tv = _named(msg.theta)
        sn, sv = _named(msg.sigma)
        return cls(**common, trial_id=msg.trial_id, k=int(msg.k), t=float(msg.t), x_names=xn,
                   x_values=xv, y_names=yn, y_values=yv, has_theta=msg.theta is not None,
                   theta_names=tn, theta_values=tv, has_sigma=msg.sigma is not None,
                   sigma_names=sn, sigma_values=sv)  # fmt: skip
    if isinstance(msg, Trial):
        return cls(**common, trial_id=msg.trial_id, event=msg.event,
                   profile_name=msg.profile_name, profile_hash=msg.profile_hash,
                   model=msg.model, vehicle=msg.vehicle, channels=list(msg.channels),
                   identified=list(msg.identified), sample_period=float(msg.sample_period),
                   duration=float(msg.duration), lead=float(msg.lead),
                   rate_factor=float(msg.rate_factor), n_commands=int(msg.n_commands),
                   reason=msg.reason, design_json=json.dumps(msg.design, sort_keys=True),
                   profile=msg.profile)  # fmt: skip
    if isinstance(msg, Estimate):
        pe = store.types["auv_excite_msgs/msg/ParameterEstimate"]
        params = [pe(name=p.name, estimate=float(p.estimate), has_crlb_std=p.crlb_std is not None,
                     crlb_std=float(p.crlb_std if p.crlb_std is not None else 0.0))
                  for p in msg.parameters]  # fmt: skip
        return cls(**common, trial_id=msg.trial_id, final=bool(msg.final),
                   t_start=float(msg.t_start), t_end=float(msg.t_end),
                   n_samples=int(msg.n_samples), parameters=params,
                   converged=bool(msg.converged), message=msg.message,
                   source=msg.source)  # fmt: skip
    return cls(**common, node=msg.node, key=msg.key, reason=msg.reason, detail=msg.detail,
               payload_b64=msg.payload_b64, payload_len=int(msg.payload_len))  # fmt: skip


def _joints(store, ns: int, table):
    """``sensor_msgs/JointState`` of fin angles [rad] (position) and thrust [N] (effort)."""
    names, values = _named(table)
    fins = np.array([not n.startswith("X_") for n in names], dtype=bool)
    return store.types["sensor_msgs/msg/JointState"](
        header=_header(store, ns), name=names, position=np.where(fins, values, 0.0),
        velocity=np.zeros(0), effort=np.where(fins, 0.0, values),
    )  # fmt: skip


def _odometry(store, ns: int, x: dict):
    """``nav_msgs/Odometry`` of a 6-DOF true state, in ROS frames (REP 103)."""
    t = store.types
    q = quaternion_from_ned_frd(quaternion_from_euler([x["phi"], x["theta"], x["psi"]]), "enu")
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(x["y"]), y=float(x["x"]), z=-float(x["z"])),
        orientation=t["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]),
                                                      z=float(q[2]), w=float(q[3])),
    )  # fmt: skip
    vec = t["geometry_msgs/msg/Vector3"]
    twist = t["geometry_msgs/msg/Twist"](
        linear=vec(x=float(x["u"]), y=-float(x["v"]), z=-float(x["w"])),  # FRD -> FLU
        angular=vec(x=float(x["p"]), y=-float(x["q"]), z=-float(x["r"])),
    )
    zeros = np.zeros(36)
    return t["nav_msgs/msg/Odometry"](
        header=_header(store, ns, "map"), child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=zeros),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=zeros),
    )  # fmt: skip


def export_ros2(log: LogContents, out_dir: str | Path, *, prefix: str | None = None) -> dict:
    """Write ``log`` as a rosbag2 folder at ``out_dir`` (MCAP storage, CDR).

    Parameters
    ----------
    log : LogContents
        The trial's log as :func:`~auv_excite.middleware.recording.read_log` read it.
    out_dir : str or Path
        The folder to create; refused if it exists.
    prefix : str, optional
        Topic prefix of the standard-type topics; default the contract keys' vehicle
        prefix (``/auv/<vehicle>``).

    Returns
    -------
    dict
        Messages written per topic.
    """
    try:
        from rosbags.rosbag2 import StoragePlugin, Writer  # the optional [ros] extra
    except ImportError:
        raise RosbagExportError(
            "--export-ros2 needs rosbags: pip install 'auv-excite[ros]'"
        ) from None
    out = Path(out_dir)
    if out.exists():
        raise RosbagExportError(f"--export-ros2 {str(out)!r} exists; give a new folder")
    store = _typestore()
    counts: dict[str, int] = {}
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections: dict[str, object] = {}

        def put(topic: str, msgtype: str, message, ns: int) -> None:
            conn = connections.get(topic)
            if conn is None:
                conn = connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conn, int(ns), bytes(store.serialize_cdr(message, msgtype)))
            counts[topic] = counts.get(topic, 0) + 1

        for m in log.messages:
            msg = m.decode()
            topic = "/" + m.topic.lstrip("/")
            put(topic, f"auv_excite_msgs/msg/{_TYPE_OF[type(msg)]}", _typed(store, msg),
                m.log_time_ns)  # fmt: skip
            base = prefix or topic.rpartition("/")[0]
            if isinstance(msg, Command):
                put(f"{base}/fins/cmd", "sensor_msgs/msg/JointState",
                    _joints(store, msg.stamp_ns, msg.u), m.log_time_ns)  # fmt: skip
            elif isinstance(msg, Measurement):
                put(f"{base}/fins/applied", "sensor_msgs/msg/JointState",
                    _joints(store, msg.stamp_ns, msg.u_applied), m.log_time_ns)  # fmt: skip
            elif isinstance(msg, Truth) and all(k in msg.x for k in _POSE + _TWIST):
                put(f"{base}/odom", "nav_msgs/msg/Odometry", _odometry(store, msg.stamp_ns, msg.x),
                    m.log_time_ns)  # fmt: skip
    return counts
