"""MCAP recorder and reader: schemas, CRCs, times, refused payloads, recovery after a kill."""

import json
import math
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from auv_excite.middleware import contract as c
from auv_excite.middleware.recording import McapRecorder, RecordingError, SequenceTracker, read_log

KEYS = c.Keys("testbot")


def _meas(k: int) -> c.Measurement:
    return c.Measurement(
        k, 1_000_000_000 + k, "tr", k, 0.05 * k, 0.05, {"v": 0.001 * k}, {"delta_r": 0.1}
    )


def _write(path, n=500, **kw):
    with McapRecorder(path, KEYS, **kw) as rec:
        rec.add_metadata("trial", {"trial_id": "tr", "rate_factor": 4.0})
        for k in range(n):
            m = _meas(k)
            rec.write(
                KEYS.meas,
                c.encode(m),
                log_time_ns=2_000_000_000 + k,
                publish_time_ns=m.stamp_ns,
                seq=m.seq,
            )
        rec.write_refused(
            KEYS.cmd, b"\xffgarbage", reason="utf8", detail="not UTF-8", node="sim", log_time_ns=5
        )
    return path


def test_round_trip_finished_file_with_crcs(tmp_path):
    path = _write(tmp_path / "a.mcap")
    log = read_log(path, validate_crcs=True)
    assert log.finished and log.lost_bytes == 0 and log.problem == ""
    assert log.counts() == {KEYS.meas: 500, KEYS.errors: 1}
    assert set(log.schemas.values()) == {"jsonschema"}
    assert log.metadata["trial"] == {"trial_id": "tr", "rate_factor": "4.0"}
    meas = [m for m in log.messages if m.kind == "meas"]
    assert [m.decode() for m in meas] == [_meas(k) for k in range(500)]
    assert meas[7].publish_time_ns == _meas(7).stamp_ns and meas[7].log_time_ns == 2_000_000_007
    assert log.sequence_gaps()[KEYS.meas] == {
        "received": 500,
        "first": 0,
        "missing": 0,
        "backwards": 0,
    }
    err = log.decoded("errors")[0]
    assert err.reason == "utf8" and err.payload_len == 8 and err.node == "sim"


def test_official_reader_reads_it_with_crcs(tmp_path):
    from mcap.reader import make_reader

    path = _write(tmp_path / "b.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 501
        for sch in summary.schemas.values():
            assert sch.encoding == "jsonschema" and json.loads(sch.data)["type"] == "object"
        assert {ch.message_encoding for ch in summary.channels.values()} == {"json"}
        n = sum(1 for _ in reader.iter_messages())
    assert n == 501


def test_rerun_mcap_check_accepts_the_file(tmp_path):
    exe = shutil.which("rerun") or str(__import__("pathlib").Path(sys.executable).parent / "rerun")
    path = _write(tmp_path / "c.mcap")
    res = subprocess.run(
        [exe, "mcap", "check", str(path)], capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 0, res.stdout + res.stderr


def test_truncated_file_recovers_complete_chunks_and_reports_loss(tmp_path):
    full = _write(tmp_path / "d.mcap", n=3000, chunk_size=4096)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    log = read_log(cut)
    assert not log.finished
    n = log.counts()[KEYS.meas]
    assert 0 < n < 3000
    assert [m.decode().seq for m in log.messages if m.kind == "meas"] == list(range(n))
    assert log.lost_bytes > 0 and "not finished" in log.report()


def test_recorder_refuses_foreign_keys_and_bad_options(tmp_path):
    with McapRecorder(tmp_path / "e.mcap", KEYS) as rec:
        with pytest.raises(RecordingError, match="not a key of auv/testbot"):
            rec.write("auv/other/meas", b"{}", log_time_ns=0, publish_time_ns=0, seq=0)
    with pytest.raises(RecordingError, match="chunk_size"):
        McapRecorder(tmp_path / "f.mcap", KEYS, chunk_size=10)
    with pytest.raises(RecordingError, match="does not exist"):
        read_log(tmp_path / "missing.mcap")


def test_sequence_tracker_counts_gaps_and_resets():
    t = SequenceTracker()
    for s in [0, 1, 2, 5, 6, 3]:
        t.update("k", s)
    assert t.summary()["k"] == {"received": 6, "first": 0, "missing": 2, "backwards": 1}
    t.update("late", 4)  # a stream joined late: reported as its first number, not a gap
    assert t.gaps["late"] == 0 and t.summary()["late"]["first"] == 4
    strict = SequenceTracker(count_join=True)
    strict.update("late", 4)
    assert strict.gaps["late"] == 4


def test_sigkilled_recorder_loses_at_most_the_flush_period(tmp_path):
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(
        f"""
        import time, sys
        from auv_excite.middleware import contract as c
        from auv_excite.middleware.recording import McapRecorder
        keys = c.Keys("testbot")
        rec = McapRecorder({str(path)!r}, keys, flush_period=0.1)
        k = 0
        while True:
            now = time.time_ns()
            m = c.Measurement(k, now, "tr", k, 0.01 * k, 0.01, {{"v": 0.0}}, {{"delta_r": 0.0}})
            rec.write(keys.meas, c.encode(m), log_time_ns=now, publish_time_ns=now, seq=k)
            if k == 0:
                print("started", flush=True)
            k += 1
            time.sleep(0.001)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "started"
    time.sleep(1.0)
    killed_at = time.time_ns()
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    log = read_log(path)
    assert not log.finished
    seqs = [m.sequence for m in log.messages]
    assert seqs == list(range(len(seqs))) and len(seqs) > 100
    lost_s = (killed_at - log.messages[-1].log_time_ns) / 1e9
    assert lost_s < 0.5  # flush period 0.1 s plus scheduling slack on a busy machine


def test_a_file_that_is_not_mcap_is_refused_but_one_cut_in_its_magic_is_read(tmp_path):
    other, empty, cut = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    other.write_text("not an MCAP file")
    empty.write_bytes(b"")
    cut.write_bytes(b"\x89MCA")  # a recorder killed while writing the magic
    with pytest.raises(RecordingError, match="is not an MCAP file"):
        read_log(other)
    with pytest.raises(RecordingError, match="is empty"):
        read_log(empty)
    log = read_log(cut)
    assert not log.finished and log.messages == [] and log.problem


def test_recorder_never_overwrites_a_log(tmp_path):
    path = tmp_path / "t.mcap"
    _write(path, n=5)
    before = path.read_bytes()
    with pytest.raises(RecordingError, match="exists; a recorder never overwrites"):
        McapRecorder(path, KEYS)
    assert path.read_bytes() == before


def test_free_log_stem_counts_up_past_existing_logs(tmp_path):
    from auv_excite.middleware.recording import free_log_stem

    assert free_log_stem(tmp_path, "t1") == "t1"
    (tmp_path / "t1.mcap").write_bytes(b"")
    (tmp_path / "t1-2.mcap").write_bytes(b"")
    assert free_log_stem(tmp_path, "t1") == "t1-3"


def _native_log(path):
    """A log with contract messages and the Foxglove-native channels: the fixed frames,
    a vehicle heading east at 1.5 m/s, 45° roll, and two events."""
    from auv_excite.middleware.review import euler_to_quaternion

    with McapRecorder(path, KEYS) as rec:
        rec.write_static_frames(log_time_ns=1_000)
        for k in range(20):
            t = 1_000_000_000 + k * 50_000_000
            m = _meas(k)
            rec.write(KEYS.meas, c.encode(m), log_time_ns=t, publish_time_ns=m.stamp_ns, seq=k)
            q = euler_to_quaternion(math.pi / 4, 0.0, math.pi / 2)
            rec.write_pose([0.0, 1.5 * 0.05 * k, 2.0], q, log_time_ns=t, stamp_ns=t)
        rec.write_event("trial tr start", name="player", log_time_ns=t)
        rec.write_event("refused 1 payload", level="warning", name="identifier", log_time_ns=t)
    return path


def test_foxglove_channels_are_read_past_and_decode_as_the_named_types(tmp_path):
    # The well-known schemas decode with protobuf's own runtime from the schema record
    # alone (as Foxglove does), and the contract's reader skips them.
    from google.protobuf import descriptor_pool, message_factory
    from google.protobuf.descriptor_pb2 import FileDescriptorSet
    from mcap.reader import make_reader

    path = _native_log(tmp_path / "native.mcap")
    log = read_log(path)
    assert log.counts() == {KEYS.meas: 20} and len(log.decoded("meas")) == 20
    assert log.other_channels == {"/tf": 22, "/vehicle/pose": 20, "/events": 2}
    seen = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if schema.encoding != "protobuf":
                continue
            pool = descriptor_pool.DescriptorPool()
            fds = FileDescriptorSet.FromString(schema.data)
            for fd in fds.file:
                pool.Add(fd)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            seen.setdefault(channel.topic, []).append((schema.name, cls.FromString(message.data)))
    assert {t: {n for n, _ in v} for t, v in seen.items()} == {
        "/tf": {"foxglove.FrameTransform"}, "/vehicle/pose": {"foxglove.PoseInFrame"},
        "/events": {"foxglove.Log"},
    }  # fmt: skip
    frames = [(m.parent_frame_id, m.child_frame_id) for _, m in seen["/tf"]]
    assert frames[:2] == [("map", "world_ned"), ("base_frd", "base_link")]
    assert set(frames[2:]) == {("world_ned", "base_frd")}
    last = seen["/vehicle/pose"][-1][1]
    assert last.frame_id == "world_ned" and last.pose.position.y == pytest.approx(1.425)
    assert [m.message for _, m in seen["/events"]] == ["trial tr start", "refused 1 payload"]


def test_the_fixed_frames_turn_enu_into_ned_and_frd_into_flu():
    import numpy as np

    from auv_excite.middleware.recording import STATIC_FRAMES

    def rotate(q, v):
        u, w = np.array(q[:3]), q[3]
        return 2 * u.dot(v) * u + (w * w - u.dot(u)) * np.array(v) + 2 * w * np.cross(u, v)

    frames = {(p, ch): q for p, ch, _, q in STATIC_FRAMES}
    ned_in_enu = frames[("map", "world_ned")]
    np.testing.assert_allclose(rotate(ned_in_enu, [1, 0, 0]), [0, 1, 0], atol=1e-12)  # north
    np.testing.assert_allclose(rotate(ned_in_enu, [0, 1, 0]), [1, 0, 0], atol=1e-12)  # east
    np.testing.assert_allclose(rotate(ned_in_enu, [0, 0, 1]), [0, 0, -1], atol=1e-12)  # down
    flu_in_frd = frames[("base_frd", "base_link")]
    np.testing.assert_allclose(rotate(flu_in_frd, [0, 1, 0]), [0, -1, 0], atol=1e-12)  # left
    np.testing.assert_allclose(rotate(flu_in_frd, [0, 0, 1]), [0, 0, -1], atol=1e-12)  # up


def test_rerun_imports_the_native_channels_as_transforms_poses_and_text(tmp_path):
    from rerun.chunk import RrdReader

    path = _native_log(tmp_path / "native.mcap")
    rrd = tmp_path / "native.rrd"
    exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    run = subprocess.run([exe, "mcap", "convert", str(path), "-o", str(rrd)],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert run.returncode == 0, run.stderr
    comps: dict[str, set] = {}
    for chunk in RrdReader(rrd).stream().to_chunks():
        comps.setdefault(chunk.entity_path, set()).update(chunk.to_record_batch().schema.names)
    assert {"Transform3D:translation", "Transform3D:quaternion"} <= comps["/tf"]
    assert "InstancePoses3D:translations" in comps["/vehicle/pose"]
    assert "TextLog:text" in comps["/events"]


def test_the_foxglove_layout_names_only_what_a_trial_log_has():
    from auv_excite.middleware.recording import STATIC_FRAMES

    doc = json.loads((Path(__file__).parents[1] / "docs/foxglove/trial-layout.json").read_text())
    panels = set(doc["configById"])

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert set(leaves(doc["layout"])) == panels
    keys = c.Keys("hydrolab300")
    topics = {f'"{keys.meas}"', f'"{keys.estimate}"', "/studio_script/estimate_bands"}
    for panel, config in doc["configById"].items():
        for p in config.get("paths", []):
            assert any(p["value"].startswith(t) for t in topics), (panel, p["value"])
    frames = {ch for _, ch, _, _ in STATIC_FRAMES} | {"map", "world_ned", "base_frd"}
    assert doc["configById"]["3D!pose"]["followTf"] in frames
    script = doc["userNodes"]["bands"]["sourceCode"]
    assert keys.estimate in script and "crlb_std" in script
