"""``replay LOG --export-ros2 OUT``: the log as a rosbag2 folder that ROS 2 tools read.

The folder is read back with rosbags' own reader and CDR (``AnyReader``, which takes the
message definitions from the bag itself, not from this project), and every message is
compared with the JSON log's.
"""

import math

import numpy as np
import pytest

from auv_excite.cli.main import main
from auv_excite.ingest.frames import euler_from_quaternion, quaternion_to_ned_frd
from auv_excite.middleware import contract as c
from auv_excite.middleware.recording import McapRecorder, read_log
from auv_excite.middleware.rosbag import RosbagExportError, export_ros2

rosbags = pytest.importorskip("rosbags")
from rosbags.highlevel import AnyReader  # noqa: E402

KEYS = c.Keys("hydrolab300")
PARAMS = [c.ParameterEstimate("Yv", -1900.0, 12.5), c.ParameterEstimate("Yvv", -2000.0, None)]


def _messages():
    x = {"u": 1.5, "v": 0.1, "w": -0.05, "p": 0.01, "q": -0.02, "r": 0.03, "phi": 0.1,
         "theta": -0.2, "psi": 2.5, "x": 10.0, "y": -3.0, "z": 2.0}  # fmt: skip
    out = [
        c.Trial(
            0,
            1_000,
            "tr",
            "start",
            profile_name="p",
            profile_hash="ab" * 32,
            model="6dof",
            vehicle="hydrolab300",
            channels=["delta_rT"],
            identified=["Yv", "Yvv"],
            sample_period=0.05,
            duration=1.0,
            lead=0.5,
            n_commands=20,
            design={"criterion": "trace", "k": 8, "robust": True},
            profile='{"format": "auv-excite.profile/1"}',
        ),  # fmt: skip
        c.ErrorReport(0, 2_000, "sim", KEYS.cmd, "schema", "seq: not an integer", "AAA=", 3),
    ]
    for k in range(5):
        out.append(c.Command(k, 3_000 + k, "tr", 0.05 * k, {"delta_rT": 0.01 * k}))
        out.append(c.Measurement(k, 4_000 + k, "tr", k, 0.05 * k, 0.05,
                                 {"u": 1.5, "phi": 0.1 * k}, {"delta_rT": 0.01 * k},
                                 ["delta_rT"] if k == 4 else [], k, 3_000 + k,
                                 3_500 + k))  # fmt: skip
        out.append(c.Truth(k, 5_000 + k, "tr", k, 0.05 * k, x, {"u": 1.5},
                           {"Yv": -1936.0} if k == 0 else None))  # fmt: skip
    out.append(c.Estimate(0, 6_000, "tr", True, 0.0, 0.25, 5, PARAMS, True, "ok"))
    out.append(c.Trial(1, 7_000, "tr", "end", n_commands=5))
    return out


@pytest.fixture
def log(tmp_path):
    path = tmp_path / "t.mcap"
    with McapRecorder(path, KEYS) as rec:
        for i, m in enumerate(_messages()):
            if m.kind == "errors":
                rec.write_report(m, log_time_ns=10_000 + i)
            else:
                key = getattr(KEYS, m.kind)
                rec.write(key, c.encode(m), log_time_ns=10_000 + i, publish_time_ns=m.stamp_ns,
                          seq=m.seq)  # fmt: skip
    return path


def _read(folder):
    with AnyReader([folder]) as reader:
        return [
            (conn.topic, conn.msgtype, ts, reader.deserialize(raw, conn.msgtype))
            for conn, ts, raw in reader.messages()
        ]


def _table(names, values):
    return dict(zip(names, (float(v) for v in values), strict=True))


def test_the_bag_holds_every_message_of_the_log_field_for_field(log, tmp_path):
    out = tmp_path / "bag"
    counts = export_ros2(read_log(log), out)
    got = _read(out)
    ours = [(m, m.decode()) for m in read_log(log).messages]
    typed = [g for g in got if g[1].startswith("auv_excite_msgs/")]
    contract_topics = {"/" + m.topic for m, _ in ours}
    assert len(typed) == len(ours) == sum(counts[t] for t in contract_topics)
    for (topic, _, ts, r), (m, msg) in zip(typed, ours, strict=True):
        assert topic == "/" + m.topic and ts == m.log_time_ns
        assert (
            r.seq == msg.seq and r.header.stamp.sec * 10**9 + r.header.stamp.nanosec == msg.stamp_ns
        )
        if isinstance(msg, c.Command):
            assert _table(r.u_names, r.u_values) == msg.u and r.neutral == msg.neutral
        elif isinstance(msg, c.Measurement):
            assert _table(r.y_names, r.y_values) == msg.y and r.k == msg.k
            assert _table(r.u_applied_names, r.u_applied_values) == msg.u_applied
            assert list(r.clipped) == msg.clipped and r.cmd_seq == msg.cmd_seq
            assert (r.cmd_stamp_ns, r.cmd_recv_ns) == (msg.cmd_stamp_ns, msg.cmd_recv_ns)
        elif isinstance(msg, c.Truth):
            assert _table(r.x_names, r.x_values) == msg.x
            assert (_table(r.theta_names, r.theta_values) if r.has_theta else None) == msg.theta
        elif isinstance(msg, c.Trial):
            assert (r.event, r.model, list(r.identified), r.n_commands) == (
                msg.event, msg.model, msg.identified, msg.n_commands)  # fmt: skip
            assert r.profile == msg.profile and r.profile_hash == msg.profile_hash
        elif isinstance(msg, c.Estimate):
            assert [(p.name, p.estimate, p.crlb_std if p.has_crlb_std else None)
                    for p in r.parameters] == [(p.name, p.estimate, p.crlb_std)
                                               for p in msg.parameters]  # fmt: skip
        else:
            assert (r.node, r.key, r.reason, r.payload_len) == (
                msg.node, msg.key, msg.reason, msg.payload_len)  # fmt: skip
    assert counts["/auv/hydrolab300/fins/cmd"] == 5 and counts["/auv/hydrolab300/odom"] == 5


def test_standard_types_are_in_ros_frames(log, tmp_path):
    export_ros2(read_log(log), tmp_path / "bag")
    got = {(t, mt): r for t, mt, _, r in _read(tmp_path / "bag")}
    odom = got[("/auv/hydrolab300/odom", "nav_msgs/msg/Odometry")]
    assert (odom.header.frame_id, odom.child_frame_id) == ("map", "base_link")
    p, o = odom.pose.pose.position, odom.pose.pose.orientation
    assert (p.x, p.y, p.z) == (-3.0, 10.0, -2.0)  # ENU: east, north, up
    q = quaternion_to_ned_frd([o.x, o.y, o.z, o.w], "enu")
    np.testing.assert_allclose(euler_from_quaternion(q), [0.1, -0.2, 2.5], atol=1e-12)
    tw = odom.twist.twist
    assert (tw.linear.x, tw.linear.y, tw.linear.z) == (1.5, -0.1, 0.05)  # FLU
    assert (tw.angular.x, tw.angular.y, tw.angular.z) == (0.01, 0.02, -0.03)
    fins = got[("/auv/hydrolab300/fins/applied", "sensor_msgs/msg/JointState")]
    assert list(fins.name) == ["delta_rT"] and math.isclose(fins.position[0], 0.04)


def test_the_command_writes_the_bag_and_refuses_an_existing_folder(log, tmp_path, capsys):
    out = tmp_path / "bag"
    assert main(["replay", str(log), "--no-estimate", "--export-ros2", str(out)]) == 0
    assert "rosbag2 written to" in capsys.readouterr().err
    assert (out / "metadata.yaml").is_file() and list(out.glob("*.mcap"))
    assert main(["replay", str(log), "--no-estimate", "--export-ros2", str(out)]) == 2
    assert "exists; give a new folder" in capsys.readouterr().err
    with pytest.raises(RosbagExportError, match="exists"):
        export_ros2(read_log(log), out)
