"""The ROS 2 bridge node: a ROS 2 vehicle takes part in a trial through CDR messages on Zenoh.

It stands where the simulator stands. The mapping file of the log import
(:mod:`auv_excite.ingest.mapping`, ``docs/ROS2_LOGS.md``) says which ROS topics and fields
are the model's inputs and outputs, in which units and frames; each topic's message type is
given with ``topic_types``.

- **Commands out**: a valid ``cmd`` of the running trial, from the session that started
  it, goes out as one ROS message per command topic: each mapped input's field set to the
  commanded value converted back to the topic's unit, scale and frame (SI / ``factor``),
  every other field zero. An input's command topic is its ``[inputs.*]`` topic, or the
  topic ``command_topics`` names for it; then the ``[inputs.*]`` topic is read as the fin
  feedback. The trial's end or abort, and ``command_timeout`` without a command, send the
  neutral command (the model's ``u0``).
- **Sensors in**: each mapped sensor topic (the outputs' and the feedback's) is decoded
  from CDR and each of its channels converted to SI in the model's frames with the log
  import's own functions (:func:`auv_excite.ingest.series.field_values`,
  :func:`~auv_excite.ingest.series.si_values`).
- **One ``meas`` per message of the clock topic** (``clock_topic``: the sensor topic the
  vehicle publishes last in each sample; it may be left out when there is only one), with
  the newest value of every channel: ``y`` the mapped outputs, ``u_applied`` the fin
  feedback (the command last sent for an input without feedback), ``k`` counted from 0 at
  each trial start, ``t = k · dt``. A vehicle that publishes every topic once per sample
  period, the clock topic last, gives one ``meas`` per sample with every value of that
  sample; a lost message leaves its channel at its previous sample for one ``meas``
  (counted in ``stale``). With sensors at different rates, a slower topic is held from one
  sample to the next (counted in ``stale``) and a faster one's samples between two clock
  messages are left out (counted in ``superseded``): make the clock the slowest topic to
  use only fresh values. ``dt`` is the ``dt`` setting (the clock topic's period), else the
  running trial's sample period; during a trial a ``meas`` that comes more than twice or
  less than half ``dt`` (vehicle time, the trial's rate factor applied) after the
  previous one is counted in ``off_period`` and the first is logged. So every ``meas`` has
  every output, and the identifier and replay use it as the simulator's.
- Malformed CDR, non-finite values and foreign commands are counted per key and reason
  and dropped; the node keeps running. The other topics of the domain (the one subscriber
  takes ``<domain>/**``) are not the bridge's and are passed over uncounted.

Keys and tokens are rmw_zenoh's (:mod:`auv_excite.middleware.ros2`), or zenoh-bridge-ros2dds's
plain topic keys with ``layout = "zenoh-bridge-ros2dds"`` (no attachment, no ROS tokens).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from auv_excite.core.errors import AuvExciteError
from auv_excite.ingest.mapping import ChannelSource, LogMap
from auv_excite.ingest.series import WRAPPED, field_values, si_values
from auv_excite.middleware.contract import (
    Command,
    Keys,
    Measurement,
    Trial,
    publisher_options,
)
from auv_excite.middleware.nodes.common import (
    Inbox,
    NodeExit,
    Refusals,
    SeqPublisher,
    is_finite_number,
    prefer_the_worker,
)
from auv_excite.middleware.ros2 import (
    LAYOUTS,
    Ros2Error,
    Ros2Types,
    attachment,
    dds_type_name,
    entity_gid,
    entity_token,
    node_token,
    set_field,
    topic_key,
)
from auv_excite.middleware.zenoh_config import ZenohSettings, session_scope, undeclare

__all__ = ["BridgeConfig", "BridgeSummary", "BridgeTopic", "plan_bridge", "run_bridge"]

log = logging.getLogger("auv_excite.nodes.ros2_bridge")

#: The bridge's liveliness token in the contract (``auv/<vehicle>/@node/ros2_bridge``):
#: a player started with ``--require ros2_bridge`` waits for it.
NODE_NAME = "ros2_bridge"


@dataclass(frozen=True)
class BridgeConfig:
    """Settings of the ROS 2 bridge.

    Parameters
    ----------
    log_map : LogMap
        The mapping file (:func:`auv_excite.ingest.mapping.load_map`).
    topic_types : dict of str to str
        ROS message type of every mapped topic (``{"/dvl/twist":
        "geometry_msgs/msg/TwistStamped"}``), command topics included.
    command_topics : dict of str to str
        Input channel → the topic its commands go to, when that is not its ``[inputs.*]``
        topic (which is then read as its fin feedback).
    definitions : dict of str to str
        The vehicle's own message types: ``package/msg/Name`` → ``.msg`` text.
    clock_topic : str or None
        The sensor topic whose every message makes a ``meas``: the one the vehicle
        publishes last in each sample; None is allowed only with one sensor topic.
    layout : str
        ``"rmw_zenoh"`` or ``"zenoh-bridge-ros2dds"``.
    domain : int
        ROS domain id [-] (``ROS_DOMAIN_ID``).
    node_name, namespace : str
        The ROS node the bridge appears as.
    dt : float or None
        Sample period of the ``meas`` stream [s]; None: the running trial's.
    command_timeout : float
        Longest wall time without a command of the running trial before the neutral
        command goes out and the trial is released [s].
    key_vehicle : str or None
        Vehicle name of the contract's keys (default: the map's vehicle).
    zenoh : ZenohSettings
    max_items : int or None
        Stop after handling this many payloads (tests); None to run until stopped.
    """

    log_map: LogMap
    topic_types: dict = field(default_factory=dict)
    command_topics: dict = field(default_factory=dict)
    definitions: dict = field(default_factory=dict)
    clock_topic: str | None = None
    layout: str = "rmw_zenoh"
    domain: int = 0
    node_name: str = "auv_excite_bridge"
    namespace: str = "/"
    dt: float | None = None
    command_timeout: float = 1.0
    key_vehicle: str | None = None
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    max_items: int | None = None

    def __post_init__(self):
        if self.layout not in LAYOUTS:
            raise AuvExciteError(f"layout {self.layout!r} is not known; choose one of "
                                 f"{list(LAYOUTS)}")  # fmt: skip
        if not (isinstance(self.domain, int) and 0 <= self.domain <= 232):
            raise AuvExciteError(f"ROS domain id must be an integer in [0, 232], got "
                                 f"{self.domain!r}")  # fmt: skip
        if self.dt is not None and not (is_finite_number(self.dt) and 1e-4 <= self.dt <= 10):
            raise AuvExciteError(f"dt must be in [1e-4, 10] s or None, got {self.dt!r}")
        if not (is_finite_number(self.command_timeout) and self.command_timeout > 0):
            raise AuvExciteError(
                f"command_timeout must be a finite time > 0 [s], got {self.command_timeout!r}"
            )


@dataclass
class BridgeSummary:
    """What the bridge did (printed as its exit summary)."""

    exit_code: int = NodeExit.OK
    commands: int = 0
    ros_sent: dict = field(default_factory=dict)
    ros_received: dict = field(default_factory=dict)
    measurements: int = 0
    superseded: int = 0
    stale: int = 0
    off_period: int = 0
    trials: int = 0
    command_timeouts: int = 0
    refused: dict = field(default_factory=dict)
    dropped: int = 0
    keys: dict = field(default_factory=dict)
    message: str = ""


@dataclass(frozen=True)
class BridgeTopic:
    """One ROS topic of the bridge: its type, Zenoh key and the channels on it."""

    topic: str
    msgtype: str
    type_hash: str
    key: str
    direction: str  # "out" (commands) or "in" (sensors, feedback)
    sources: tuple  # ChannelSource of each channel on it


def plan_bridge(config: BridgeConfig, types: Ros2Types) -> tuple[list, list]:
    """The command topics and the sensor topics of ``config``, each typed and checked:
    a topic without a type, a type rosbags does not know, or a field the type lacks is
    refused with :class:`Ros2Error` naming it."""
    m = config.log_map
    inputs = {s.channel: s for s in m.inputs}
    unknown = sorted(set(config.command_topics) - set(inputs))
    if unknown:
        raise Ros2Error(f"command topics given for {unknown}, which are not mapped inputs "
                        f"{list(inputs)}")  # fmt: skip
    out: dict[str, list[ChannelSource]] = {}
    sensed: dict[str, list[ChannelSource]] = {}
    for s in m.inputs:
        cmd_topic = config.command_topics.get(s.channel, s.topic)
        out.setdefault(cmd_topic, []).append(s)
        if s.channel in config.command_topics:
            sensed.setdefault(s.topic, []).append(s)
    for s in m.outputs:
        sensed.setdefault(s.topic, []).append(s)
    both = sorted(set(out) & set(sensed))
    if both:
        raise Ros2Error(f"topic(s) {both} would carry both commands and sensor data; give the "
                        "commands their own topic (--command-topic CHANNEL=TOPIC)")  # fmt: skip
    missing = sorted(t for t in {**out, **sensed} if t not in config.topic_types)
    if missing:
        raise Ros2Error(
            f"no message type for topic(s) {missing}; give each as --topic-type "
            "TOPIC=package/msg/Name (e.g. /dvl/twist=geometry_msgs/msg/TwistStamped)"
        )

    def typed(topic, srcs, direction):
        msgtype = config.topic_types[topic]
        type_hash = types.type_hash(msgtype)
        sample = types.default(msgtype)
        for s in srcs:
            try:
                field_values(sample, s, msgtype)
            except AuvExciteError as exc:
                raise Ros2Error(f"{s.table}: {exc}") from None
            if direction == "out" and s.kind != "scalar":
                raise Ros2Error(f"{s.table}: a command goes to one number, not a vector")
        key = topic_key(topic, msgtype, type_hash, domain=config.domain, layout=config.layout)
        return BridgeTopic(topic, msgtype, type_hash, key, direction, tuple(srcs))

    planned = ([typed(t, s, "out") for t, s in out.items()],
               [typed(t, s, "in") for t, s in sensed.items()])  # fmt: skip
    clock = config.clock_topic
    if clock is None and len(sensed) > 1 or clock is not None and clock not in sensed:
        raise Ros2Error(
            f"clock topic {clock!r}: give --clock-topic, the sensor topic the vehicle "
            f"publishes last in each sample; one of {sorted(sensed)}"
        )
    return planned


class _RosPublisher:
    """A ROS 2 publisher on Zenoh: numbered from 1, with rmw_zenoh's attachment."""

    def __init__(self, session, topic: BridgeTopic, gid: bytes | None):
        self.topic, self.gid = topic, gid
        self._pub = session.declare_publisher(
            topic.key, encoding=zenoh.Encoding.APPLICATION_CDR,
            congestion_control=zenoh.CongestionControl.BLOCK, express=True,
        )  # fmt: skip
        self.seq = 1
        self.sent = 0

    def put(self, payload: bytes) -> None:
        if self.gid is None:
            self._pub.put(payload)
        else:
            self._pub.put(payload, attachment=attachment(self.seq, time.time_ns(), self.gid))
        self.seq += 1
        self.sent += 1


def run_bridge(config: BridgeConfig, stop: threading.Event) -> BridgeSummary:
    """Run the bridge until ``stop`` is set (or ``max_items``).

    Parameters
    ----------
    config : BridgeConfig
    stop : threading.Event
        Set by a signal handler or a test to end the run cleanly.
    """
    types = Ros2Types(config.definitions)
    commands_out, sensors_in = plan_bridge(config, types)
    m = config.log_map
    model = m.build_model()
    keys = Keys(config.key_vehicle or model.vehicle.name)
    prefer_the_worker()
    names_in, names_out = model.input_names, model.output_names
    u0 = dict(zip(names_in, np.asarray(model.u0, dtype=float).tolist(), strict=True))
    feedback = {s.channel for t in sensors_in for s in t.sources if s.role == "input"}
    by_key = {t.key: t for t in sensors_in}
    summary = BridgeSummary(keys={t.topic: t.key for t in [*commands_out, *sensors_in]})
    refusals = Refusals(NODE_NAME)
    inbox = Inbox(keys={keys.cmd, keys.trial, *by_key})
    rmw = config.layout == "rmw_zenoh"
    timeout_ns = int(config.command_timeout * 1e9)

    with session_scope(config.zenoh) as session:
        zid = str(session.info.zid())
        tokens = [session.liveliness().declare_token(keys.node(NODE_NAME))]
        nid = 0
        if rmw:
            node = node_token(config.domain, zid, nid, config.node_name, config.namespace)
            tokens.append(session.liveliness().declare_token(node))
        publishers = {}
        for eid, t in enumerate([*commands_out, *sensors_in], start=1):
            token = None
            if rmw:
                token = entity_token(
                    "MP" if t.direction == "out" else "MS", config.domain, zid, nid, eid,
                    config.node_name, t.topic, dds_type_name(t.msgtype), t.type_hash,
                    namespace=config.namespace,
                )  # fmt: skip
                tokens.append(session.liveliness().declare_token(token))
            if t.direction == "out":
                publishers[t.topic] = _RosPublisher(session, t, entity_gid(token) if rmw else None)

        def sensed(sample) -> None:
            if str(sample.key_expr) in by_key:  # not our own commands, not other topics
                inbox.callback(sample)

        # One subscriber for every sensor topic: zenoh-python runs each subscriber's
        # callback on its own thread, so only one keeps the vehicle's order of messages.
        subs = [session.declare_subscriber(k, inbox.callback) for k in (keys.trial, keys.cmd)]
        subs.append(session.declare_subscriber(f"{config.domain}/**" if rmw else "**", sensed))
        meas_pub = SeqPublisher(session, keys.meas, **publisher_options("meas"))

        sent = dict(u0)  # the command last sent, per input [SI]
        latest: dict[str, float] = {}  # newest value per channel [SI]
        clock = config.clock_topic or sensors_in[0].topic
        fresh: set[str] = set()  # topics with a new message since the last meas
        held_cmd = (-1, 0, 0)
        owner: tuple[str, str] | None = None  # (trial id, zid of its player)
        due_ns = 0
        trial_id, k, dt = "", 0, config.dt or 0.05
        speed = 1.0  # the running trial's rate factor [x real time]
        last_emit = [0]  # monotonic time of the last meas of the trial [ns]
        handled = 0

        def send(u: dict) -> None:
            for t in commands_out:
                msg = types.default(t.msgtype)
                for s in t.sources:
                    set_field(msg, s.path, float(u[s.channel]) / s.factor)
                publishers[t.topic].put(types.encode(msg, t.msgtype))
            sent.update(u)

        released: list = [None]  # (trial id, zid) of the trial released last

        def release(why: str) -> None:
            nonlocal owner, trial_id, held_cmd
            log.info("trial %s: %s; neutral command sent", owner[0], why)
            released[0] = owner
            owner, trial_id, held_cmd = None, "", (-1, 0, 0)
            send(u0)

        def on_contract(item) -> None:
            nonlocal owner, trial_id, k, dt, held_cmd, due_ns, speed
            msg = refusals.decode(keys, item)
            if isinstance(msg, Trial):
                if msg.event == "start":
                    if owner is not None and (msg.trial_id, item.zid) != owner:
                        refusals.add(item.key, "ownership", f"start of {msg.trial_id!r} while "
                                     f"trial {owner[0]!r} runs")  # fmt: skip
                        return
                    if owner is None:
                        owner, trial_id, k = (msg.trial_id, item.zid), msg.trial_id, 0
                        dt = config.dt or float(msg.sample_period)
                        speed = float(msg.rate_factor)
                        last_emit[0] = 0
                        summary.trials += 1
                        lead = min(msg.lead, msg.duration, 60.0) / max(msg.rate_factor, 1e-3)
                        due_ns = time.monotonic_ns() + int(lead * 1e9) + timeout_ns
                elif owner is not None and (msg.trial_id, item.zid) == owner:
                    release(msg.event)
            elif isinstance(msg, Command):
                if (
                    owner is None
                    and (msg.trial_id, item.zid) == released[0]
                    and all(v == u0.get(c) for c, v in msg.u.items())
                ):
                    return  # the player's neutral end, after its end message: sent already
                if owner is None or (msg.trial_id, item.zid) != owner:
                    refusals.add(item.key, "ownership", lambda: f"command for trial "
                                 f"{msg.trial_id!r} from {item.source or 'an unknown publisher'}"
                                 ", not the running trial's player")  # fmt: skip
                    return
                bad = [c for c in msg.u if c not in names_in]
                if bad:
                    refusals.add(item.key, "semantic", f"command channels {bad} are not "
                                 f"inputs {list(names_in)}")  # fmt: skip
                    return
                send({**sent, **msg.u})
                held_cmd = (msg.seq, msg.stamp_ns, item.recv_ns)
                summary.commands += 1
                due_ns = time.monotonic_ns() + timeout_ns

        def on_ros(item, t: BridgeTopic) -> None:
            nonlocal k
            try:
                data = types.decode(item.payload, t.msgtype)
                values = {s.channel: float(si_values(s, field_values(data, s, t.msgtype))[0])
                          for s in t.sources}  # fmt: skip
            except AuvExciteError as exc:
                refusals.add(item.key, "cdr", str(exc))
                return
            for s in t.sources:  # φ, ψ of a quaternion continued past ±π, as the log import
                if s.kind == "quaternion" and s.channel in WRAPPED and s.channel in latest:
                    turns = np.round((latest[s.channel] - values[s.channel]) / (2 * np.pi))
                    values[s.channel] += 2 * np.pi * turns
            if not all(np.isfinite(v) for v in values.values()):
                refusals.add(item.key, "value", f"non-finite value(s) {values}")
                return
            summary.ros_received[t.topic] = summary.ros_received.get(t.topic, 0) + 1
            if t.topic in fresh and t.topic != clock:
                summary.superseded += 1
            latest.update(values)
            fresh.add(t.topic)
            if t.topic != clock:
                return
            if len(latest) < sum(len(s.sources) for s in sensors_in):
                fresh.clear()
                return  # a channel never heard of yet: no meas
            if len(fresh) < len(sensors_in):
                summary.stale += 1
            fresh.clear()
            y = {n: latest[n] for n in names_out if n in latest}
            u = {c: latest[c] if c in feedback else sent[c] for c in names_in}
            now = time.monotonic_ns()
            if owner is not None and last_emit[0]:
                gap = (now - last_emit[0]) * 1e-9 * speed  # [s vehicle time]
                if not 0.5 * dt <= gap <= 2.0 * dt:
                    summary.off_period += 1
                    if summary.off_period == 1:
                        log.warning(
                            "ros2 bridge: samples %.3g s apart where dt is %g s: give "
                            "--dt the period of the slowest sensor topic",
                            gap,
                            dt,
                        )
            last_emit[0] = now if owner is not None else 0
            seq, stamp_ns = meas_pub.stamp()
            meas_pub.put(Measurement(seq, stamp_ns, trial_id, k, k * dt, dt, y, u, [],
                                     *held_cmd))  # fmt: skip
            summary.measurements += 1
            k += 1

        try:
            send(u0)
            while not stop.is_set():
                item = inbox.get(0.05)
                if owner is not None and time.monotonic_ns() > due_ns:
                    summary.command_timeouts += 1
                    release(f"no command for {config.command_timeout:g} s")
                if item is None:
                    continue
                try:
                    t = by_key.get(item.key)
                    if t is not None:
                        on_ros(item, t)
                    else:
                        on_contract(item)
                except Exception as exc:  # one bad payload: count it, keep the bridge
                    log.exception("ros2 bridge: handling a payload on %s failed", item.key)
                    refusals.add(item.key, "internal", f"{type(exc).__name__}: {exc}")
                handled += 1
                if config.max_items is not None and handled >= config.max_items:
                    break
        except Exception as exc:  # the node's own failure: say so, exit 1
            log.exception("ros2 bridge: internal error")
            summary.exit_code = NodeExit.FAILED
            summary.message = f"internal error {type(exc).__name__}: {exc}"
        finally:
            if owner is not None:  # stopped or failed mid-trial: leave the fins neutral
                try:
                    send(u0)
                    log.info("trial %s: bridge stopping; neutral command sent", owner[0])
                except Exception:  # best effort: the session may be gone already
                    log.exception("ros2 bridge: the neutral command on stopping failed")
            undeclare(*subs, *tokens)
    summary.ros_sent = {t: p.sent for t, p in publishers.items()}
    summary.refused = refusals.as_dict()
    summary.dropped = inbox.dropped
    return summary
