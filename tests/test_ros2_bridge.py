"""The ROS 2 bridge: rmw_zenoh's format (golden values from its source), the CDR it sends
and reads (decoded by rosbags), refusals, and a sway trial with a ROS 2 vehicle behind it.

Nodes run in threads of this process, each with its own Zenoh session on its own loopback
port (multicast scouting off), as in ``tests/test_nodes.py``.
"""

import math
import queue
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from zenoh.ext import Int64, UInt8, z_serialize

from auv_excite.cli.main import main
from auv_excite.ingest.mapping import load_map
from auv_excite.middleware import contract as c
from auv_excite.middleware import ros2
from auv_excite.middleware.nodes import (
    IdentifierConfig,
    NodeExit,
    PlayerConfig,
    run_identifier,
    run_player,
)
from auv_excite.middleware.nodes.common import SeqPublisher
from auv_excite.middleware.nodes.ros2_bridge import BridgeConfig, plan_bridge, run_bridge
from auv_excite.middleware.nodes.sim import true_parameters
from auv_excite.middleware.replay import replay_log
from auv_excite.middleware.zenoh_config import free_tcp_ports, mesh, open_session
from auv_excite.models import build_model
from tests.ros2_vehicle import F64, IMU, TOPIC_TYPES, TWIST, Ros2Vehicle
from tests.test_nodes import Node, sway_plan

MAP = Path(__file__).resolve().parents[1] / "docs" / "maps" / "sway.toml"
KEYS = c.Keys("hydrolab300")
SIGMA = {"v": 2e-4, "vdot": 5e-4}
COMMANDS = {"delta_r": "/fins/rudder_cmd"}


def _config(settings, **kw):
    return BridgeConfig(log_map=load_map(MAP), topic_types=TOPIC_TYPES, command_topics=COMMANDS,
                        clock_topic="/imu/data", zenoh=settings, **kw)  # fmt: skip


# --------------------------------------------------------------------------------------
# The format, against values written out from rmw_zenoh's source (ros2/rmw_zenoh, rolling;
# commits in ros2.RMW_ZENOH_SOURCE).


def test_format_topic_keys_follow_rmw_zenoh_and_zenoh_bridge_ros2dds():
    types = ros2.Ros2Types()
    h = types.type_hash(TWIST)
    assert h.startswith("RIHS01_") and len(h) == 7 + 64
    # liveliness_utils.cpp, TopicInfo::TopicInfo: domain / strip_slashes(name) / type / hash;
    # the type is the fastrtps type support's name, rosidl's <pkg>::msg::dds_::<Name>_
    assert ros2.topic_key("/dvl/twist", TWIST, h, domain=3) == (
        f"3/dvl/twist/geometry_msgs::msg::dds_::TwistStamped_/{h}"
    )
    assert (
        ros2.topic_key("/a/b/", F64, "RIHS01_x") == "0/a/b/std_msgs::msg::dds_::Float64_/RIHS01_x"
    )
    # zenoh-bridge-ros2dds: the ROS topic without its leading '/'
    assert ros2.topic_key("/dvl/twist", TWIST, h, layout="zenoh-bridge-ros2dds") == "dvl/twist"


def test_format_attachment_bytes_are_zenoh_cpps_serializer_of_seq_stamp_and_gid():
    gid = bytes(range(16))
    raw = ros2.attachment(1, 1_700_000_000_123_456_789, gid)
    # attachment_helpers.cpp, AttachmentData::serialize_to_zbytes: serialize(int64 seq),
    # serialize(int64 source_timestamp), serialize(std::array<uint8_t, 16> gid); zenoh-cpp's
    # ext/serialization.hxx writes an int64 as 8 bytes little-endian and a std::array as a
    # sequence (__serialize_sequence_with_serializer): LEB128 length 0x10, then the bytes.
    golden = bytes.fromhex("010000000000000015cd853dfe9c971710") + gid
    assert raw == golden and len(raw) == 33
    # the same bytes from zenoh's own serializer (the format zenoh-cpp shares)
    ours = z_serialize((Int64(1), Int64(1_700_000_000_123_456_789), [UInt8(b) for b in gid]))
    assert ours.to_bytes() == golden
    assert ros2.parse_attachment(raw) == (1, 1_700_000_000_123_456_789, gid)
    for bad in (raw[:-1], raw + b"\0", raw[:16] + b"\x11" + raw[17:], b""):
        with pytest.raises(ros2.Ros2Error, match="33 bytes"):
            ros2.parse_attachment(bad)


def test_format_liveliness_tokens_and_gid_follow_rmw_zenoh():
    # liveliness_utils.cpp, Entity::Entity: @ros2_lv/domain/zid/nid/id/entity/enclave/ns/
    # node[/topic/type/hash/qos], '/' mangled to '%' (mangle_name); qos_to_keyexpr leaves a
    # field empty where it equals qos.cpp's default (reliable, volatile, keep-last 42)
    h = "RIHS01_" + "ab" * 32
    tok = ros2.entity_token("MP", 0, "1f2e", 0, 3, "auv_excite_bridge", "/fins/rudder_cmd",
                            "std_msgs::msg::dds_::Float64_", h)  # fmt: skip
    assert tok == (
        "@ros2_lv/0/1f2e/0/3/MP/%/%/auv_excite_bridge/%fins%rudder_cmd/"
        f"std_msgs::msg::dds_::Float64_/{h}/::,10:,:,:,,"
    )
    assert ros2.qos_keyexpr(42) == "::,:,:,:,,"
    assert ros2.node_token(7, "1f2e", 0, "n", "/ns/a") == "@ros2_lv/7/1f2e/0/0/NN/%/%ns%a/n"
    # 13 non-empty chunks for a publisher (Entity::make's validation)
    parts = tok.split("/")
    assert len(parts) == 13 and all(parts) and parts[5] == "MP"
    # the gid: XXH3-128 of the token, low64 then high64 (little-endian memcpy)
    import xxhash

    d = xxhash.xxh3_128(tok.encode()).intdigest()
    gid = ros2.entity_gid(tok)
    assert gid[:8] == (d & (2**64 - 1)).to_bytes(8, "little")
    assert gid[8:] == (d >> 64).to_bytes(8, "little")


# --------------------------------------------------------------------------------------
# On the wire


class _Capture:
    def __init__(self, session, key):
        self.q = queue.Queue()
        self.sub = session.declare_subscriber(
            key, lambda s: self.q.put((str(s.key_expr), s.payload.to_bytes(),
                                       s.attachment.to_bytes() if s.attachment else None))
        )  # fmt: skip

    def get(self, timeout=10.0):
        return self.q.get(timeout=timeout)


def _wait(cond, timeout=15.0):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.02)
    return cond()


def test_the_bridge_sends_cdr_commands_reads_cdr_sensors_and_refuses_malformed_cdr():
    z_bridge, z_peer = mesh(free_tcp_ports(2))
    types = ros2.Ros2Types()
    bridge = Node(run_bridge, _config(z_bridge, dt=0.05))
    with open_session(z_peer) as s:
        tokens = queue.Queue()
        lv = s.liveliness().declare_subscriber("@ros2_lv/**",
                                               lambda x: tokens.put(str(x.key_expr)))  # fmt: skip
        key = {t: ros2.topic_key(t, ty, types.type_hash(ty)) for t, ty in TOPIC_TYPES.items()}
        cmds = _Capture(s, key["/fins/rudder_cmd"])
        meas = _Capture(s, KEYS.meas)
        bridge.start()
        first = cmds.get()  # the neutral command on start
        assert types.decode(first[1], F64).data == 0.0
        trial_pub = _start(s, "t-w")  # a start and one command from this session, the owner
        k, raw, att = cmds.get()
        assert k == key["/fins/rudder_cmd"]
        msg = types.decode(raw, F64)
        assert msg.__msgtype__ == F64
        assert msg.data == pytest.approx(-5.0, abs=1e-12)  # deg, the map's scale = -1
        n, ts, gid = ros2.parse_attachment(att)
        assert n == 2 and abs(ts - time.time_ns()) < 5e9  # the neutral command was 1
        # the publisher's token is discoverable and its gid is the attachment's
        assert _wait(lambda: tokens.qsize() >= 5)  # node, 1 publisher, 3 subscriptions
        seen = [tokens.get() for _ in range(tokens.qsize())]
        pub_tok = [t for t in seen if "/MP/" in t and "%fins%rudder_cmd" in t]
        assert len(pub_tok) == 1 and ros2.entity_gid(pub_tok[0]) == gid
        assert sum("/MS/" in t for t in seen) == 3 and sum("/NN/" in t for t in seen) == 1
        for t in seen:
            assert t.startswith("@ros2_lv/0/") and all(t.split("/"))
        # malformed CDR on a sensor topic: counted, the bridge keeps going
        pubs = {t: s.declare_publisher(key[t]) for t in ("/fins/rudder", "/dvl/twist", "/imu/data")}
        pubs["/dvl/twist"].put(b"\x00\x01\x00\x00\x07")
        fb, tw, imu = types.default(F64), types.default(TWIST), types.default(IMU)
        fb.data, tw.twist.linear.y, imu.linear_acceleration.y = -5.0, 0.25, -0.5
        for t, m in (("/fins/rudder", fb), ("/dvl/twist", tw), ("/imu/data", imu)):
            pubs[t].put(types.encode(m, TOPIC_TYPES[t]))
        got = c.decode("meas", meas.get()[1])
        # a second sample 0.3 s later (dt is 0.05 s) with two DVL messages: the newest is
        # taken, the other counted as superseded, the late sample as off its period; then a
        # clock message alone: the other channels held (stale), too soon after (off period)
        time.sleep(0.3)
        for t, m, y in (("/dvl/twist", tw, 0.4), ("/dvl/twist", tw, 0.5),
                        ("/fins/rudder", fb, -5.0), ("/imu/data", imu, -1.0),
                        ("/imu/data", imu, -2.0)):  # fmt: skip
            if t == "/imu/data":
                m.linear_acceleration.y = y
            elif t == "/dvl/twist":
                m.twist.linear.y = y
            pubs[t].put(types.encode(m, TOPIC_TYPES[t]))
        second = c.decode("meas", meas.get()[1])
        third = c.decode("meas", meas.get()[1])
        # the trial's end from its owner: the neutral command goes out
        seq, stamp = trial_pub.stamp()
        trial_pub.put(c.Trial(seq, stamp, "t-w", "end", "p", "0" * 64, "sway", "hydrolab300",
                              ["delta_r"], ["Yv"], 0.05, 5.0, 0.0, 1.0, 1))  # fmt: skip
        assert types.decode(cmds.get()[1], F64).data == 0.0
        lv.undeclare()
    summary = bridge.finish()
    assert summary.refused == {key["/dvl/twist"]: {"cdr": 1}}
    # FLU -> FRD and the map's units and signs, as the log import converts
    assert got.trial_id == "t-w" and got.k == 0 and got.dt == 0.05
    assert got.y == {"v": pytest.approx(-0.25), "vdot": pytest.approx(0.5)}
    assert got.u_applied == {"delta_r": pytest.approx(math.radians(5.0))}
    assert got.cmd_seq == 0
    assert second.k == 1 and second.t == pytest.approx(0.05)
    assert second.y == {"v": pytest.approx(-0.5), "vdot": pytest.approx(1.0)}
    assert third.k == 2 and third.y == {"v": pytest.approx(-0.5), "vdot": pytest.approx(2.0)}
    assert summary.commands == 1 and summary.measurements == 3
    assert summary.superseded == 1 and summary.stale == 1 and summary.off_period == 2


def _start(s, trial_id):
    """A trial start and a 5° rudder command from session ``s`` (the trial's owner)."""
    trial_pub, cmd_pub = SeqPublisher(s, KEYS.trial), SeqPublisher(s, KEYS.cmd)
    time.sleep(0.5)
    seq, stamp = trial_pub.stamp()
    trial_pub.put(c.Trial(seq, stamp, trial_id, "start", "p", "0" * 64, "sway", "hydrolab300",
                          ["delta_r"], ["Yv"], 0.05, 5.0, 0.0, 1.0, 100))  # fmt: skip
    time.sleep(0.2)
    seq, stamp = cmd_pub.stamp()
    cmd_pub.put(c.Command(seq, stamp, trial_id, 0.0, {"delta_r": math.radians(5.0)}))
    return trial_pub


def test_zenoh_bridge_ros2dds_layout_uses_plain_keys_and_goes_neutral_without_commands():
    z_bridge, z_peer = mesh(free_tcp_ports(2))
    types = ros2.Ros2Types()
    bridge = Node(run_bridge, _config(z_bridge, layout="zenoh-bridge-ros2dds",
                                      command_timeout=0.5))  # fmt: skip
    with open_session(z_peer) as s:
        cmds = _Capture(s, "fins/rudder_cmd")
        bridge.start()
        key, raw, att = cmds.get()
        assert key == "fins/rudder_cmd" and att is None
        assert types.decode(raw, F64).data == 0.0
        _start(s, "t-quiet")
        assert types.decode(cmds.get()[1], F64).data == pytest.approx(-5.0)
        # no further command: after command_timeout the neutral command goes out
        t0 = time.monotonic()
        assert types.decode(cmds.get()[1], F64).data == 0.0
        assert 0.3 < time.monotonic() - t0 < 3.0
    summary = bridge.finish()
    assert summary.exit_code == NodeExit.OK and summary.command_timeouts == 1


def test_refusals_name_the_topic_type_or_field(tmp_path, capsys):
    types = ros2.Ros2Types()
    m = load_map(MAP)
    missing = {k: v for k, v in TOPIC_TYPES.items() if k != "/imu/data"}
    with pytest.raises(ros2.Ros2Error, match=r"no message type for topic\(s\) \['/imu/data'\]"):
        plan_bridge(BridgeConfig(m, missing, COMMANDS, clock_topic="/imu/data"), types)
    with pytest.raises(ros2.Ros2Error, match="'foo_msgs/msg/Twist' is not a ROS 2 type"):
        plan_bridge(BridgeConfig(m, {**TOPIC_TYPES, "/dvl/twist": "foo_msgs/msg/Twist"},
                                 COMMANDS, clock_topic="/imu/data"), types)  # fmt: skip
    with pytest.raises(ros2.Ros2Error, match=r"\[outputs.v\].*field 'twist.linear.y' does not"):
        plan_bridge(BridgeConfig(m, {**TOPIC_TYPES, "/dvl/twist": F64}, COMMANDS,
                                 clock_topic="/imu/data"), types)  # fmt: skip
    with pytest.raises(ros2.Ros2Error, match="both commands and sensor data"):
        plan_bridge(BridgeConfig(m, TOPIC_TYPES, {"delta_r": "/dvl/twist"}), types)
    with pytest.raises(ros2.Ros2Error, match=r"give --clock-topic.*\['/dvl/twist', '/fins/"):
        plan_bridge(BridgeConfig(m, TOPIC_TYPES, COMMANDS), types)
    with pytest.raises(ros2.Ros2Error, match="clock topic '/fins/rudder_cmd'"):
        plan_bridge(BridgeConfig(m, TOPIC_TYPES, COMMANDS, clock_topic="/fins/rudder_cmd"),
                    types)  # fmt: skip
    # the command line: exit 2 with the reason, no session opened
    argv = ["node", "ros2-bridge", "--map", str(MAP), "--topic-type", "/fins/rudder=" + F64]
    assert main(argv) == 2
    assert "no message type for topic(s)" in capsys.readouterr().err
    missing_file = tmp_path / "nowhere.msg"
    assert main([*argv, "--msg-def", f"auv_msgs/msg/FinState={missing_file}"]) == 2
    assert "--msg-def auv_msgs/msg/FinState=" in capsys.readouterr().err


# --------------------------------------------------------------------------------------
# A sway trial through the bridge


@pytest.mark.realtime
def test_a_sway_trial_through_the_bridge_with_a_ros2_vehicle_is_within_3_crlb(tmp_path):
    z_id, z_bridge, z_vehicle, z_play = mesh(free_tcp_ports(4))
    model = build_model("sway")
    theta = true_parameters(model, "prior", 7)
    vehicle = Ros2Vehicle(z_vehicle, theta, SIGMA, seed=3, rate_factor=4.0)
    bridge = Node(run_bridge, _config(z_bridge))
    config = IdentifierConfig(trial_id="t-ros2", out_dir=tmp_path, rolling_period=0.0, rrd=False,
                              zenoh=z_id)  # fmt: skip
    ident = Node(run_identifier, config)
    plan = sway_plan(duration=8.0)
    vehicle.start()
    bridge.start()
    ident.start()
    try:
        player = run_player(
            PlayerConfig(plan, "t-ros2", rate_factor=4.0, require=("ros2_bridge", "identifier"),
                         zenoh=z_play),
            threading.Event(),
        )  # fmt: skip
        assert player.exit_code == NodeExit.OK and player.event == "end", player
        ident.join(120)
    finally:
        summary = ident.finish()
        b = bridge.finish()
        vehicle.finish()
    assert summary.exit_code == 0 and summary.final is not None, summary
    # every command the bridge took went out as CDR (with the neutral ones at its start and
    # at the trial's end), and the vehicle received them all; Zenoh may drop commands on a
    # loaded machine (the contract's cmd publisher drops under congestion, as every
    # vehicle sees it), so their number is not the profile's here
    assert b.refused == {} and b.dropped == 0, b
    assert b.ros_sent == {"/fins/rudder_cmd": b.commands + 2}, b
    # (the first neutral one may precede the vehicle's subscription): numbered from 1 with
    # no gap in the attachments, up to the last
    seqs = [fields[0] for _, fields in vehicle.commands]
    assert vehicle.bad_attachments == 0 and seqs[0] <= 2
    assert seqs == list(range(seqs[0], b.commands + 3))
    res = replay_log(tmp_path / "t-ros2.mcap")
    assert res.live_final is not None and res.max_relative_difference <= 1e-9
    # one meas per vehicle sample, none lost in the window (8.25 s at 0.05 s)
    assert b.superseded == 0 and b.measurements >= res.estimate.n_samples == 165
    truth = dict(zip(model.parameter_names, np.asarray(theta).tolist(), strict=True))
    for p in res.estimate.parameters:
        assert abs(p.estimate - truth[p.name]) <= 3 * p.crlb_std, (p, truth[p.name])


FIN_STATE = "std_msgs/Header header\nfloat64[4] angles_deg\nfloat64 thrust_n\n"


def test_a_vehicles_own_message_type_is_typed_from_its_definition():
    m = load_map(MAP.parent / "6dof.toml")
    topics = {"/fins/state": "auv_msgs/msg/FinState", "/odom": "nav_msgs/msg/Odometry",
              "/imu/data": IMU}  # fmt: skip
    with pytest.raises(ros2.Ros2Error, match="'auv_msgs/msg/FinState' is not a ROS 2 type"):
        plan_bridge(BridgeConfig(m, topics, clock_topic="/odom"), ros2.Ros2Types())
    types = ros2.Ros2Types({"auv_msgs/msg/FinState": FIN_STATE})
    out, sensed = plan_bridge(BridgeConfig(m, topics, clock_topic="/odom"), types)
    (fins,) = out
    assert fins.key.startswith("0/fins/state/auv_msgs::msg::dds_::FinState_/RIHS01_")
    assert [s.channel for s in fins.sources] == ["delta_rT", "delta_rB", "delta_sR", "delta_sL",
                                                 "X_prop"]  # fmt: skip
    assert {t.topic for t in sensed} == {"/odom", "/imu/data"}
    # a command message as the bridge builds it: each input's field, SI / factor
    msg = types.default(fins.msgtype)
    for s, u in zip(fins.sources, (0.1, -0.1, 0.05, 0.0, 12.0), strict=True):
        ros2.set_field(msg, s.path, u / s.factor)
    back = types.decode(types.encode(msg, fins.msgtype), fins.msgtype)
    assert back.angles_deg.tolist() == pytest.approx(np.degrees([0.1, -0.1, 0.05, 0.0]))
    assert back.thrust_n == 12.0
    with pytest.raises(ros2.Ros2Error, match="does not parse"):
        ros2.Ros2Types({"auv_msgs/msg/FinState": "float64[ angles"})


def test_a_bridge_stopped_mid_trial_leaves_the_fins_neutral():
    """Stopped while a trial owns it (a signal, a crash of its loop), the bridge sends the
    neutral command before it goes: a real vehicle never keeps the last fin deflection."""
    z_bridge, z_peer = mesh(free_tcp_ports(2))
    types = ros2.Ros2Types()
    bridge = Node(run_bridge, _config(z_bridge, layout="zenoh-bridge-ros2dds",
                                      command_timeout=60.0))  # fmt: skip
    with open_session(z_peer) as s:
        cmds = _Capture(s, "fins/rudder_cmd")
        bridge.start()
        assert types.decode(cmds.get()[1], F64).data == 0.0  # on start
        _start(s, "t-stop")
        assert types.decode(cmds.get()[1], F64).data == pytest.approx(-5.0)
        summary = bridge.finish()  # mid-trial, long before the command timeout
        assert types.decode(cmds.get(timeout=5.0)[1], F64).data == 0.0
    assert summary.command_timeouts == 0
