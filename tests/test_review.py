"""rerun review: entity layout, blueprint, file validity, quaternion convention."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from synthetic_logs import synthetic_sway_log

from auv_excite.middleware import contract as c
from auv_excite.middleware.review import (
    ReviewError,
    ReviewLog,
    build_blueprint,
    euler_to_quaternion,
)


def test_quaternion_of_zyx_euler_angles():
    q = euler_to_quaternion(0.0, 0.0, np.pi / 2)  # yaw 90 deg about z (down)
    np.testing.assert_allclose(q, [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)], atol=1e-15)
    rng = np.random.default_rng(0)
    a = rng.uniform(-3, 3, size=(100, 3))
    qs = euler_to_quaternion(a[:, 0], a[:, 1], a[:, 2])
    np.testing.assert_allclose(np.linalg.norm(qs, axis=1), 1.0, atol=1e-14)

    # roll then pitch then yaw (R = Rz Ry Rx): compare with the product of axis quaternions
    def mul(p, q):
        (x1, y1, z1, w1), (x2, y2, z2, w2) = p, q
        return np.array(
            [
                w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            ]
        )

    phi, theta, psi = a[0]
    qx = [np.sin(phi / 2), 0, 0, np.cos(phi / 2)]
    qy = [0, np.sin(theta / 2), 0, np.cos(theta / 2)]
    qz = [0, 0, np.sin(psi / 2), np.cos(psi / 2)]
    np.testing.assert_allclose(qs[0], mul(mul(qz, qy), qx), atol=1e-14)


def test_review_needs_a_sink():
    with pytest.raises(ReviewError, match="needs a sink"):
        ReviewLog(None)


def test_review_file_has_the_blueprint_and_the_entities(tmp_path):
    from rerun.chunk import RrdReader

    path = tmp_path / "r.rrd"
    with ReviewLog(path, recording_id="test") as r:
        r.trial(
            c.Trial(0, 1, "tr", "start", channels=["delta_r"], identified=["Yv"]), ["v", "vdot"]
        )
        for k in range(50):
            t = 0.05 * k
            r.command(c.Command(k, 1, "tr", t, {"delta_r": 0.1}), t + 0.25)
            r.measurement(c.Measurement(k, 1, "tr", k, t, 0.05, {"v": 0.01, "vdot": 0.0},
                                        {"delta_r": 0.1}))  # fmt: skip
            r.truth(c.Truth(k, 1, "tr", k, t, {"v": 0.01}, {"v": 0.01, "vdot": 0.0},
                            {"Yv": -1936.0} if k == 0 else None))  # fmt: skip
        r.estimate(c.Estimate(0, 1, "tr", True, 0.0, 2.5, 50,
                              [c.ParameterEstimate("Yv", -1900.0, 20.0)], True))  # fmt: skip
    reader = RrdReader(path)
    assert len(reader.blueprints()) == 1 and len(reader.recordings()) == 1
    paths = {ch.entity_path for ch in reader.stream().to_chunks()}
    for p in [
        "/inputs/commanded/delta_r", "/inputs/applied/delta_r", "/outputs/v/measured",
        "/outputs/v/true", "/estimates/Yv/estimate", "/estimates/Yv/plus_2sigma",
        "/estimates/Yv/minus_2sigma", "/estimates/Yv/true", "/world/vehicle", "/world/path",
    ]:  # fmt: skip
        assert p in paths, p
    exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    res = subprocess.run([exe, "rrd", "verify", str(path)], capture_output=True, timeout=120)
    assert res.returncode == 0, res.stderr


def _six_dof_messages(k, with_position):
    t = 0.05 * k
    x = {"phi": 0.0, "theta": 0.0, "psi": np.pi / 2, "u": 1.5, "v": 0.0, "w": 0.0}
    if with_position:
        x |= {"x": 0.0, "y": 1.5 * t, "z": 2.0}
    meas = c.Measurement(k, 1, "tr", k, t, 0.05, {n: x[n] for n in ("phi", "theta", "psi", "u")},
                         {"delta_rT": 0.0})  # fmt: skip
    return meas, c.Truth(k, 1, "tr", k, t, x, {"u": 1.5}, None)


@pytest.mark.parametrize("with_position", [True, False])
def test_review_pose_is_the_true_one_when_the_truth_has_it_else_dead_reckoned(
    tmp_path, with_position
):
    # Heading east (ψ = 90°) at 1.5 m/s: the path runs along +y, from the truth's NED
    # position when the state carries x, y, z, else dead-reckoned from the measured u, ψ.
    with ReviewLog(tmp_path / "p.rrd", recording_id="pose") as r:
        r.trial(c.Trial(0, 1, "tr", "start", model="6dof", channels=["delta_rT"]), ["u"])
        for k in range(41):
            meas, truth = _six_dof_messages(k, with_position)
            r.measurement(meas)
            r.truth(truth)
    path = np.array(r._path_points)
    assert path.shape[1] == 3 and np.ptp(path[:, 1]) == pytest.approx(1.5 * 2.0, rel=1e-9)
    np.testing.assert_allclose(path[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(path[:, 2], 2.0 if with_position else 0.0, atol=1e-12)


def test_review_keeps_only_the_trials_samples_on_its_timeline(tmp_path):
    # Samples between trials run on the power-on clock, another trial's on its own: on the
    # trial's timeline they would overlay its plots and send time backwards.
    r = ReviewLog(tmp_path / "t.rrd", recording_id="t", flush_period=1e9)
    try:
        idle = c.Measurement(0, 1, "", 0, 500.0, 0.05, {"v": 9.0}, {"delta_r": 0.0})
        r.measurement(idle)  # before any trial: not part of one
        r.trial(c.Trial(1, 1, "tr", "start", channels=["delta_r"], identified=["Yv"]), ["v"])
        for k in range(3):
            r.measurement(c.Measurement(k + 1, 1, "tr", k, 0.05 * k, 0.05, {"v": 0.01},
                                        {"delta_r": 0.1}))  # fmt: skip
            r.measurement(c.Measurement(k + 9, 1, "other", k, 7.0 + k, 0.05, {"v": 5.0},
                                        {"delta_r": 0.1}))  # fmt: skip
            r.measurement(idle)
        ts, vs = r._buf["outputs/v/measured"]
        assert ts == [0.0, 0.05, 0.1] and vs == [0.01] * 3
    finally:
        r.close()


def test_replay_review_follows_the_logs_first_trial(review_spy):
    # write_review sends the first trial's messages (start, samples, estimates) and nothing
    # recorded between trials or of a later one.
    from auv_excite.middleware.recording import LogContents, LogMessage
    from auv_excite.middleware.replay import write_review

    start = c.Trial(1, 1, "A", "start", model="sway", vehicle="hydrolab300",
                    channels=["delta_r"], identified=["Yvdot", "Yv", "Yvv"])  # fmt: skip
    msgs = [
        c.Measurement(0, 1, "", 0, 40.0, 0.05, {"v": 0.0}, {"delta_r": 0.0}),
        start,
        c.Measurement(1, 1, "A", 0, 0.0, 0.05, {"v": 0.0}, {"delta_r": 0.0}),
        c.ErrorReport(0, 1, "sim", "auv/hydrolab300/cmd", "schema", "bad", "AAA=", 3),
        c.Trial(2, 1, "B", "start", model="sway", channels=["delta_r"]),
        c.Measurement(2, 1, "B", 0, 0.0, 0.05, {"v": 1.0}, {"delta_r": 0.0}),
    ]
    records = [LogMessage(m.kind, m.kind, i, i, i, c.encode(m)) for i, m in enumerate(msgs)]
    write_review(LogContents(Path("a.mcap"), True, records), "unused.rrd")
    a = review_spy.made[-1]
    assert a.events == ["trial A start"] and a.samples["outputs/v/measured"] == [(0.0, 0.0)]
    # An identifier told --trial-id B records A's messages too, and says which it identified.
    write_review(LogContents(Path("a.mcap"), True, records, {"trial": {"trial_id": "B"}}), "x")
    b = review_spy.made[-1]
    assert b.events == ["trial B start"] and b.samples["outputs/v/measured"] == [(0.0, 1.0)]


def test_replay_with_review_decodes_the_log_once(tmp_path, monkeypatch, capsys):
    # `replay LOG --rrd R` estimates and reviews from one decoding of the log.
    import json

    from auv_excite.cli.main import main
    from auv_excite.middleware.recording import LogMessage

    path = tmp_path / "syn.mcap"
    model = synthetic_sway_log(path)
    calls = []
    real = LogMessage.decode
    monkeypatch.setattr(LogMessage, "decode", lambda self: calls.append(self.kind) or real(self))
    assert main(["replay", str(path), "--json", "--rrd", str(tmp_path / "syn.rrd")]) == 0
    assert sorted(calls) == ["meas"] * 200 + ["trial"]  # each message decoded once
    doc = json.loads(capsys.readouterr().out)
    est = {p["name"]: p for p in doc["parameters"]}
    for name, truth in zip(model.parameter_names, model.theta_nominal, strict=True):
        assert abs(est[name]["estimate"] - truth) < 4 * est[name]["crlb_std"], name
    assert (tmp_path / "syn.rrd").stat().st_size > 0


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--rrd", "/dev/null"], "--rrd review '/dev/null' is not a regular file"),
        (["--rrd", "{tmp}"], "is a directory"),
        (["--publish", "--rate-factor", "nan"], r"--rate-factor must be a number in \[0.001"),
    ],
)
def test_replay_refuses_bad_options_before_reading_the_log(tmp_path, capsys, extra, message):
    from auv_excite.cli.main import main

    path = tmp_path / "syn.mcap"
    synthetic_sway_log(path)
    argv = ["replay", str(path)] + [a.replace("{tmp}", str(tmp_path)) for a in extra]
    assert main(argv) == 2
    cap = capsys.readouterr()
    assert re.search(message, cap.err), cap.err
    assert cap.out == ""  # nothing estimated


def test_replay_prints_the_estimate_even_if_the_review_cannot_be_written(
    tmp_path, monkeypatch, capsys
):
    import auv_excite.cli.replay as replay
    from auv_excite.cli.main import main

    path = tmp_path / "syn.mcap"
    synthetic_sway_log(path)

    def fail(*a, **kw):
        raise RuntimeError("Failed to create file")  # what rerun raises

    monkeypatch.setattr(replay, "write_review", fail)
    assert main(["replay", str(path), "--rrd", str(tmp_path / "r.rrd")]) == 1
    cap = capsys.readouterr()
    assert "Yvdot" in cap.out and "Failed to create file" in cap.err


def test_replay_of_a_log_without_a_trial_names_the_file(tmp_path, capsys):
    from auv_excite.cli.main import main
    from auv_excite.middleware.recording import McapRecorder

    path = tmp_path / "empty.mcap"
    with McapRecorder(path, c.Keys("hydrolab300")):
        pass
    assert main(["replay", str(path)]) == 1
    err = capsys.readouterr().err
    assert f"{path}: no trial start message" in err and "LogContents(" not in err


def _views(part) -> list[tuple[str, object]]:
    """(view class, origin) of every view in a blueprint, depth first."""
    out = [(type(part).__name__, getattr(part, "origin", None))]
    for attr in ("root_container", "contents"):
        value = getattr(part, attr, None)
        for child in value if isinstance(value, (list, tuple)) else [value]:
            if child is not None and not isinstance(child, str):
                out += _views(child)
    return out


@pytest.mark.parametrize("outputs", [["v", "vdot"], []])
def test_the_events_view_is_there_with_or_without_outputs(outputs):
    views = _views(build_blueprint(["delta_r"], outputs, ["Yv"]))
    assert ("TextLogView", "events") in views
    assert ("Spatial3DView", "world") in views


def _chunks(path, entity) -> dict:
    from rerun.chunk import RrdReader

    out: dict = {}
    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.entity_path == entity:
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name not in ("log_time", "rerun.controls.RowId"):
                    out.setdefault(name, []).extend(batch.column(name).to_pylist())
    return out


def test_events_lie_on_the_trial_timeline_and_the_path_goes_out_in_increments(tmp_path):
    # The start at t = 0, a refusal and the end at the last sample; each flush sends only
    # the new points of the path (joined to the last one sent), never the whole path again.
    path = tmp_path / "e.rrd"
    with ReviewLog(path, recording_id="e", flush_period=0.0) as r:
        r.trial(c.Trial(0, 1, "tr", "start", model="6dof", channels=["delta_rT"]), ["u"])
        for k in range(41):
            meas, truth = _six_dof_messages(k, with_position=True)
            r.truth(truth)
            r.measurement(meas)
        r.message("errors", c.ErrorReport(0, 1, "sim", "auv/hydrolab300/cmd", "schema",
                                          "seq: not an integer", "", 12))  # fmt: skip
        r.trial(c.Trial(1, 1, "tr", "end"))
    events = _chunks(path, "/events")
    texts = [t[0] for t in events["TextLog:text"]]
    at = dict(zip(texts, (d.total_seconds() for d in events["t"]), strict=True))
    assert at["trial tr start"] == 0.0 and at["trial tr end"] == pytest.approx(2.0)
    refusal = next(t for t in texts if "refused" in t)
    assert at[refusal] == pytest.approx(2.0) and "seq: not an integer" in refusal
    strips = [s[0] for s in _chunks(path, "/world/path")["LineStrips3D:strips"]]
    assert len(strips) > 10 and max(len(s) for s in strips) <= 2  # one new point a flush
    for before, after in zip(strips, strips[1:]):
        assert after[0] == before[-1]  # each increment continues the last
    ys = [p[1] for s in strips for p in s]
    assert max(ys) - min(ys) == pytest.approx(1.5 * 2.0, rel=1e-6)
