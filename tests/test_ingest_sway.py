"""Sway identification from ROS 2 bags written by rosbags: multi-rate, jittered, ROS frames.

DVL v at 5 Hz (TwistStamped, FLU), IMU v̇ at 50 Hz (Imu, FLU specific force), rudder
feedback at 20 Hz in degrees with the opposite sign (std_msgs/Float64, no header: its log
time is its stamp); 5 % of the sensor messages lost, stamps jittered by up to 2 ms
(tests/ingest_trials.py).
"""

import json
import re
import shutil

import numpy as np
import pytest
from ingest_trials import SWAY_MAP, T0_NS, sway_trial, write_bag

from auv_excite.cli.logs import estimate_from_log
from auv_excite.cli.main import main
from auv_excite.identification.multirate import estimate_multirate
from auv_excite.ingest.mapping import loads_map
from auv_excite.ingest.series import read_series
from auv_excite.middleware.contract import Keys, Measurement, Trial, encode
from auv_excite.middleware.recording import McapRecorder
from auv_excite.middleware.replay import replay_log


@pytest.fixture(scope="module")
def trial(sway):
    return sway_trial(sway, np.random.default_rng(11))


@pytest.fixture(scope="module", params=["mcap", "sqlite3"])
def bag(request, trial, tmp_path_factory):
    return write_bag(trial, tmp_path_factory.mktemp("bag") / "sway", storage=request.param)


@pytest.fixture(scope="module")
def map_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("map") / "sway.toml"
    p.write_text(SWAY_MAP)
    return p


def test_the_estimate_from_a_bag_is_within_3_crlb_of_the_truth(sway, trial, bag):
    est = estimate_from_log(bag, loads_map(SWAY_MAP))
    r = est.result
    assert r.converged, r.message
    err = (r.theta - trial.theta) / r.crlb_std
    assert np.all(np.abs(err) < 3.0), err
    # σ per channel from its own residuals: within 10 % of the noise the trial added
    assert np.allclose(r.sigma, [trial.sigma["v"], trial.sigma["vdot"]], rtol=0.1)
    # the samples actually used: every kept message, none invented
    rows = {row["channel"]: row for row in est.series.summary()}
    for topic, name in (("/dvl/twist", "v"), ("/imu/data", "vdot")):
        assert rows[name]["samples"] == int(trial.streams[topic].keep.sum())
    assert 4.5 < rows["v"]["rate_hz"] < 5.0 and 45 < rows["vdot"]["rate_hz"] < 50


def test_stamps_come_from_header_stamp_else_log_time(trial, bag):
    series = read_series(bag, loads_map(SWAY_MAP))
    by = {s.name: s for s in series.inputs + series.outputs}
    assert by["v"].stamp_from == "header" and by["delta_r"].stamp_from == "log"
    s = trial.streams["/dvl/twist"]
    want = T0_NS + np.round(s.t[s.keep] * 1e9).astype(np.int64)
    assert np.array_equal(by["v"].stamps_ns, want)  # not the log time, 4-7 ms later
    # degrees with the opposite sign -> rad in the model's sense
    f = trial.streams["/fins/rudder"]
    assert np.allclose(by["delta_r"].values, trial.fin_u[f.keep, 0], rtol=0, atol=1e-15)
    # FLU y -> FRD: v̇ = -linear_acceleration.y, and v = -twist.linear.y by scale = -1
    assert np.allclose(by["v"].values, s.values["v"][s.keep], atol=1e-15)


def test_a_map_stamp_log_uses_the_log_time(bag):
    text = SWAY_MAP.replace('field = "twist.linear.y"', 'field = "twist.linear.y"\nstamp = "log"')
    series = read_series(bag, loads_map(text))
    v = next(s for s in series.outputs if s.name == "v")
    header = next(s for s in read_series(bag, loads_map(SWAY_MAP)).outputs if s.name == "v")
    d = (v.stamps_ns - header.stamps_ns) * 1e-9
    assert v.stamp_from == "log" and np.all((d >= 0.004 - 1e-9) & (d <= 0.007 + 1e-9))


def test_the_same_data_as_own_log_and_as_bag_give_the_same_estimates(sway, tmp_path):
    """Uniform 20 Hz data: replay of this project's own log vs the bag through the map."""
    tr = sway_trial(sway, np.random.default_rng(5), duration=30.0, uniform=True)
    bag = write_bag(tr, tmp_path / "bag")
    keys = Keys()
    log = tmp_path / "own.mcap"
    dt = 0.05
    n = tr.fin_t.size
    with McapRecorder(log, keys) as rec:
        start = Trial(0, 1, "t1", "start", model="sway", vehicle="hydrolab300",
                      channels=["delta_r"], identified=list(sway.parameter_names),
                      sample_period=dt, duration=n * dt)  # fmt: skip
        rec.write(keys.trial, encode(start), log_time_ns=1, publish_time_ns=1, seq=0)
        v, a = tr.streams["/dvl/twist"].values["v"], tr.streams["/imu/data"].values["vdot"]
        for k in range(n):
            m = Measurement(k + 1, 2 + k, "t1", k, k * dt, dt, {"v": v[k], "vdot": a[k]},
                            {"delta_r": tr.fin_u[k, 0]})  # fmt: skip
            rec.write(keys.meas, encode(m), log_time_ns=2 + k, publish_time_ns=2 + k, seq=k + 1)
    own = replay_log(log).estimate
    est = estimate_from_log(bag, loads_map(SWAY_MAP)).result
    assert est.converged and own.converged
    for p, th, c in zip(own.parameters, est.theta, est.crlb_std):
        assert abs(th - p.estimate) <= 1e-9 * abs(p.estimate)
        assert abs(c - p.crlb_std) <= 1e-9 * p.crlb_std
    # this project's own log keeps working with no map
    assert main(["estimate", "--log", str(log), "--json", str(tmp_path / "own.json")]) == 0
    doc = json.loads((tmp_path / "own.json").read_text())
    assert [p["estimate"] for p in doc["parameters"]] == [p.estimate for p in own.parameters]


def test_cli_estimate_from_a_bag_writes_the_replay_json_shape(bag, map_path, capsys):
    rc = main(["estimate", "--log", str(bag), "--map", str(map_path), "--json", "-"])
    doc = json.loads(capsys.readouterr().out)
    assert rc == 0 and doc["final"] is True and doc["converged"] is True
    assert [p["name"] for p in doc["parameters"]] == ["Yvdot", "Yv", "Yvv"]
    assert all(p["crlb_std"] > 0 and np.isfinite(p["estimate"]) for p in doc["parameters"])
    assert [o["name"] for o in doc["outputs"]] == ["v", "vdot"]
    assert {c["topic"] for c in doc["log"]["channels"]} == {"/fins/rudder", "/dvl/twist",
                                                           "/imu/data"}  # fmt: skip


def test_cli_replay_with_a_map_gives_the_same_estimate(bag, map_path, capsys):
    assert main(["estimate", "--log", str(bag), "--map", str(map_path), "--json", "-"]) == 0
    a = json.loads(capsys.readouterr().out)
    assert main(["replay", str(bag), "--map", str(map_path), "--json"]) == 0
    b = json.loads(capsys.readouterr().out)
    assert a["parameters"] == b["parameters"]


def test_a_single_mcap_file_of_the_bag_reads_the_same(trial, tmp_path):
    folder = write_bag(trial, tmp_path / "bag", storage="mcap")
    (single,) = folder.glob("*.mcap")
    alone = tmp_path / "alone.mcap"
    shutil.copy(single, alone)
    a = estimate_from_log(folder, loads_map(SWAY_MAP)).result
    b = estimate_from_log(alone, loads_map(SWAY_MAP)).result
    assert np.array_equal(a.theta, b.theta)


def test_a_lost_feedback_message_at_a_switch_has_its_switch_time_estimated(sway, tmp_path):
    """20 % of the rudder feedback lost: where a switch fell in a gap, its time is a nuisance
    (or fixed at a sample where the data leave it no freedom); the estimates stay within 3
    CRLB and σ(v̇) at its true value. Holding the old value across the gaps instead
    (``switch_times="hold"``) inflates σ(v̇) several times and names the gaps."""
    tr = sway_trial(sway, np.random.default_rng(3), duration=20.0, fin_drop=0.2)
    f = tr.streams["/fins/rudder"]
    u = tr.fin_u[:, 0]
    kept = np.flatnonzero(f.keep)
    gaps = (np.diff(kept) > 1) & (np.diff(u[kept]) != 0)  # value changes across a gap
    assert gaps.sum() > 0
    est = estimate_from_log(write_bag(tr, tmp_path / "bag"), loads_map(SWAY_MAP))
    r = est.result
    assert r.converged, r.message
    assert np.all(np.abs(r.theta - tr.theta) < 3 * r.crlb_std)
    switched = [n for n in r.nuisance_names if n.startswith("switch_delta_r_")]
    assert all(re.fullmatch(r"switch_delta_r_\d+", n) for n in switched)  # contract names
    pinned = re.search(r"\[(\d+) switch time\(s\) in a gap fixed at a sample", r.message)
    assert len(switched) + (int(pinned.group(1)) if pinned else 0) == gaps.sum()
    true_switch = f.t[np.flatnonzero(np.diff(u) != 0) + 1]
    for name, value, std in zip(r.nuisance_names, r.nuisances, r.nuisance_crlb_std):
        truth = true_switch[np.argmin(np.abs(true_switch - value))]  # switches ≥ 0.5 s apart
        assert abs(value - truth) < max(4 * std, 2e-3), (name, value, truth, std)
    assert r.sigma[1] < 1.2 * tr.sigma["vdot"]
    held = estimate_multirate(sway, est.series.to_data(), switch_times="hold")
    assert f"[{gaps.sum()} input gap(s) across a change" in held.message
    assert held.sigma[1] > 2 * tr.sigma["vdot"]


def test_an_unknown_start_is_estimated_from_the_map(sway, tmp_path, capsys):
    """The vehicle already moving at 0.15 m/s when the log starts: with ``v = "estimate"``
    the start is a nuisance estimated within 3 CRLB, the derivatives stay within 3 CRLB,
    and the JSON lists it; the plain fit from rest is far off."""
    tr = sway_trial(sway, np.random.default_rng(8), duration=30.0, x0=np.array([0.15]))
    bag = write_bag(tr, tmp_path / "bag")
    text = SWAY_MAP + '\n[initial]\nv = "estimate"\n'
    r = estimate_from_log(bag, loads_map(text)).result
    assert r.converged, r.message
    assert np.all(np.abs(r.theta - tr.theta) < 3 * r.crlb_std)
    assert r.nuisance_names[0] == "x0_v"
    assert abs(r.nuisances[0] - 0.15) < 3 * r.nuisance_crlb_std[0]
    plain = estimate_from_log(bag, loads_map(SWAY_MAP)).result
    assert np.max(np.abs(plain.theta - tr.theta) / r.crlb_std) > 5
    assert plain.sigma[0] > 3 * tr.sigma["v"]
    (tmp_path / "map.toml").write_text(text)
    argv = ["estimate", "--log", str(bag), "--map", str(tmp_path / "map.toml"), "--json", "-"]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["nuisances"][0]["name"] == "x0_v"
    assert doc["nuisances"][0]["estimate"] == pytest.approx(r.nuisances[0], rel=1e-9)


def test_a_window_selects_the_samples_inside_it(trial, bag):
    text = SWAY_MAP + "[window]\nstart = 10.0\nend = 40.0\n"
    est = estimate_from_log(bag, loads_map(text))
    s = trial.streams["/dvl/twist"]
    t = s.t[s.keep]  # from the first mapped sample, the rudder's at 0 s
    want = int(np.sum((t >= 10.0 - 1e-9) & (t <= 40.0 + 1e-9)))
    v = next(x for x in est.series.outputs if x.name == "v")
    assert v.values.size == want
    assert est.series.t_end_ns - est.series.t0_ns == 30 * 10**9
    # the rudder's last sample before 10 s is kept: its value holds at the window start
    fin = est.series.inputs[0]
    assert fin.stamps_ns[0] < est.series.t0_ns <= fin.stamps_ns[1]
    r = est.result
    assert r.converged and np.all(np.abs(r.theta - trial.theta) < 3 * r.crlb_std)


def _with_dvl(line: str) -> str:
    """The sway map with ``line`` added to its ``[outputs.v]`` table."""
    return re.sub(r"(?m)^(\[outputs\.v\].*)$", lambda m: f"{m.group(1)}\n{line}", SWAY_MAP)


def _biased(trial, dv: float):
    """The trial with a DVL that reads ``dv`` [m/s, FRD] too much (logged FLU: −dv)."""
    s = trial.streams["/dvl/twist"]
    s.values = {"v": s.values["v"] + dv}
    return trial


def test_a_known_bias_in_the_map_is_taken_off_and_an_unknown_one_estimated(sway, tmp_path):
    # A DVL offset of 5 mm/s (12 sigma) is residual the plain fit can only call noise: its
    # sigma of v is inflated. `bias = 0.005` in the map takes the offset off, `bias =
    # "estimate"` estimates it with the derivatives: sigma back at the sensor's own, the
    # derivatives within 3 CRLB, the estimated offset within a tenth of a millimetre/s.
    trial = _biased(sway_trial(sway, np.random.default_rng(21)), 0.005)
    bag = write_bag(trial, tmp_path / "bag")
    plain = estimate_from_log(bag, loads_map(SWAY_MAP)).result
    true_sigma = trial.sigma["v"]
    assert plain.sigma[0] > 5 * true_sigma
    for bias in ("0.005", '"estimate"'):
        r = estimate_from_log(bag, loads_map(_with_dvl(f"bias = {bias}"))).result
        assert r.converged and r.sigma[0] < 1.2 * true_sigma, (bias, r.sigma)
        assert np.all(np.abs(r.theta - trial.theta) < 3 * r.crlb_std), bias
    assert r.nuisance_names == ("bias_v",)
    assert abs(r.nuisances[0] - 0.005) < min(1e-4, 3 * r.nuisance_crlb_std[0])


def test_the_initial_table_sets_the_start_and_refuses_what_it_cannot_use(sway, tmp_path):
    from auv_excite.cli.logs import initial_state
    from auv_excite.ingest.mapping import MappingError

    bag = write_bag(sway_trial(sway, np.random.default_rng(22), duration=20.0), tmp_path / "b")
    measured = loads_map(SWAY_MAP + '\n[initial]\nv = "measured"\n')
    assert measured.initial == {"v": "measured"}
    est = estimate_from_log(bag, measured)
    data = est.series.to_data()
    assert est.result.converged
    assert initial_state(sway, measured, data)[0] == data.output_values[0][0]
    given = loads_map(SWAY_MAP + "\n[initial]\nv = 0.01\n")
    assert initial_state(sway, given, data)[0] == 0.01
    assert initial_state(sway, loads_map(SWAY_MAP), data) is None
    for text, message in (
        ("[initial]\nr = 0.0\n", "the sway model has no state 'r'"),
        ('[initial]\nv = "fast"\n', "v must be a finite number"),
    ):
        with pytest.raises(MappingError, match=re.escape(message)):
            loads_map(SWAY_MAP + "\n" + text)
    with pytest.raises(MappingError, match=re.escape("'bias' must be a finite number")):
        loads_map(_with_dvl('bias = "big"'))
