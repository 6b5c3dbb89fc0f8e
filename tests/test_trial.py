"""The launcher end to end: ``auv-excite trial`` as three processes on loopback, then the
log checked with independent tools and replayed from the file alone."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from auv_excite.middleware import contract as c
from auv_excite.middleware.nodes.common import SUMMARY_PREFIX
from auv_excite.middleware.recording import (
    EVENTS_TOPIC,
    POSE_TOPIC,
    PROFILE_ATTACHMENT,
    TF_TOPIC,
    VEHICLE_ATTACHMENT,
    read_log,
)
from auv_excite.middleware.trial import TrialSpec, launch_trial
from auv_excite.models import build_model
from auv_excite.models.vehicle import loads_vehicle
from auv_excite.signals import time_grid
from auv_excite.signals.profiles import profile_from_input, save_profile
from auv_excite.signals.standard import standard_input

ROOT = Path(__file__).resolve().parent.parent
KEYS = c.Keys("hydrolab300")


def _rerun() -> str:
    return shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")


def _cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """``auv-excite {trial,replay} ...`` in a fresh interpreter."""
    return subprocess.run(
        [sys.executable, "-m", "auv_excite.cli.middleware", *map(str, args)],
        capture_output=True, text=True, timeout=timeout, cwd=ROOT,
    )  # fmt: skip


def check_trial_log(mcap, rrd, ident: dict, profile_name: str, n_commands: int):
    """The checks every trial's log must pass, with independent tools where there are any:
    the MCAP reads with its CRCs validated and passes ``rerun mcap check``; every channel has
    a JSON Schema; every publisher's sequence numbers have no gaps and their counts are what
    the profile implies (each command and the neutral end; start and end; the rolling
    estimates and the final one; one measurement per sample of the trial window, k = 0..N-1);
    the .rrd passes ``rerun rrd verify``. ``ident`` is the identifier's summary. Returns the
    log."""
    log = read_log(mcap, validate_crcs=True)
    assert log.finished
    contract_topics = {KEYS.cmd, KEYS.meas, KEYS.truth, KEYS.trial, KEYS.estimate, KEYS.errors}
    assert {log.schemas[t] for t in log.schemas if t in contract_topics} == {"jsonschema"}
    # Foxglove's well-known protobuf channels beside them; nothing else
    assert {t: e for t, e in log.schemas.items() if t not in contract_topics} == {
        t: "protobuf" for t in log.other_channels
    }, (log.schemas, log.other_channels)
    assert {TF_TOPIC, EVENTS_TOPIC} <= set(log.other_channels)
    counts = log.counts()
    assert {KEYS.cmd, KEYS.meas, KEYS.truth, KEYS.trial, KEYS.estimate} <= set(counts)
    seqs = log.sequence_gaps()
    assert set(seqs) == set(counts) - {KEYS.errors}
    for topic, s in seqs.items():
        assert s["missing"] == 0 and s["backwards"] == 0, (topic, s)
        assert s["received"] == counts[topic], (topic, s, counts[topic])
    for topic in (KEYS.cmd, KEYS.trial, KEYS.estimate):
        assert seqs[topic]["first"] == 0, (topic, seqs[topic])
    assert counts[KEYS.cmd] == n_commands + 1  # every command and the neutral end
    assert counts[KEYS.trial] == 2  # start and end
    assert counts[KEYS.estimate] == ident["rolling_estimates"] + 1  # and the final one
    assert ident["recorded"] == counts
    meta = log.metadata["trial"]
    assert meta["profile_name"] == profile_name and len(meta["profile_hash"]) == 64
    assert int(meta["n_commands"]) == n_commands
    n_window = round(float(meta["duration_s"]) / float(meta["sample_period_s"]))
    ks = sorted(
        m.k
        for m in log.decoded("meas")
        if m.trial_id == meta["trial_id"] and m.t < float(meta["duration_s"]) - 1e-9
    )
    assert ks == list(range(n_window))
    assert ident["final"]["n_samples"] == n_window
    # self-contained: the profile played and the vehicle identified with ride along
    profile = json.loads(log.attachments[PROFILE_ATTACHMENT])
    assert profile["name"] == profile_name and len(profile["u"]) == n_commands
    assert loads_vehicle(log.attachments[VEHICLE_ATTACHMENT]).name
    for cmd in (["mcap", "check", str(mcap)], ["rrd", "verify", str(rrd)]):
        res = subprocess.run([_rerun(), *cmd], capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stdout + res.stderr
    return log


def replay_matches_live(mcap, live: dict, rrd=None) -> dict:
    """``auv-excite replay LOG --json`` (and ``--rrd``, verified, when given) gives the live
    final estimate ``live`` to 1e-9 relative, in the estimate message's shape. Returns the
    replay document."""
    res = _cli("replay", mcap, "--json", *(["--rrd", rrd] if rrd else []))
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["final"] is True and doc["source"] == "replay"
    assert doc["live_final"] == live  # the recorded estimate is the one the identifier reported
    for a, b in zip(doc["parameters"], live["parameters"], strict=True):
        assert a["name"] == b["name"]
        assert a["estimate"] == pytest.approx(b["estimate"], rel=1e-9, abs=0)
        assert a["crlb_std"] == pytest.approx(b["crlb_std"], rel=1e-9, abs=0)
    assert doc["max_relative_difference"] <= 1e-9
    assert doc["n_samples"] == live["n_samples"]
    # the estimate message and replay --json share one shape
    assert set(live) <= set(doc)
    if rrd:
        check = subprocess.run(
            [_rerun(), "rrd", "verify", str(rrd)], capture_output=True, timeout=120
        )
        assert check.returncode == 0
    return doc


@pytest.fixture(scope="module")
def sway_profile(tmp_path_factory):
    from auv_excite.signals.aprbs import random_aprbs

    m = build_model("sway")
    t = np.arange(0.0, 12.0, 0.05)
    u = random_aprbs(t, -np.deg2rad(10), np.deg2rad(10), 0.5, channels=1, rng=11)
    path = tmp_path_factory.mktemp("profiles") / "sway-aprbs.json"
    save_profile(profile_from_input(m, u, 0.05, name="sway-aprbs", design={"criterion": "A"}), path)
    return path


@pytest.fixture(scope="module")
def sway_trial(sway_profile, tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    spec = TrialSpec(
        profile=sway_profile, out_dir=out, trial_id="sway-t", rate_factor=4.0,
        true_params="prior", seed=5, rolling_period=4.0,
    )  # fmt: skip
    return launch_trial(spec), out


@pytest.mark.realtime
def test_trial_completes_and_estimates_within_three_crlb(sway_trial):
    outcome, out = sway_trial
    assert outcome.exit_code == 0, (outcome.message, outcome.codes)
    assert outcome.codes == {"identify": 0, "sim": 0, "player": 0}
    ident = outcome.summaries["identify"]
    assert ident["rolling_estimates"] >= 1
    truth = ident["theta_true"]
    for p in ident["final"]["parameters"]:
        assert abs(p["estimate"] - truth[p["name"]]) <= 3 * p["crlb_std"], p
    assert "err/std" in outcome.table
    assert Path(outcome.mcap) == out / "sway-t.mcap" and Path(outcome.rrd).is_file()


@pytest.mark.realtime
def test_trial_log_passes_independent_checks_and_has_no_gaps(sway_trial):
    outcome, _ = sway_trial
    ident = outcome.summaries["identify"]
    check_trial_log(outcome.mcap, outcome.rrd, ident, "sway-aprbs", n_commands=240)


@pytest.mark.realtime
def test_replay_cli_reproduces_the_live_final_estimate(sway_trial, tmp_path):
    outcome, _ = sway_trial
    live = outcome.summaries["identify"]["final"]
    doc = replay_matches_live(outcome.mcap, live, rrd=tmp_path / "replay.rrd")
    assert [p["name"] for p in doc["parameters"]] == ["Yvdot", "Yv", "Yvv"]


@pytest.mark.realtime
def test_a_log_replays_without_its_vehicle_file(tmp_path):
    # A trial with a vehicle file of its own: once the file is moved away (another
    # machine), the log's attached copy gives the live final estimate to 1e-9.
    from auv_excite.models.vehicle import vehicle_file

    folder = tmp_path / "lab"
    folder.mkdir()
    text = Path(vehicle_file("hydrolab300")).read_text(encoding="utf-8")
    assert 'name = "hydrolab300"' in text
    vehicle = folder / "labauv.toml"
    vehicle.write_text(text.replace('name = "hydrolab300"', 'name = "labauv"'), encoding="utf-8")
    m = build_model("sway", str(vehicle))
    t = time_grid(8.0, 0.05)
    u = standard_input("aprbs", m, t, amplitude=np.deg2rad(10), rng=4)
    profile = save_profile(profile_from_input(m, u, 0.05, name="lab-aprbs"), folder / "p.json")
    outcome = launch_trial(TrialSpec(profile=profile, out_dir=tmp_path / "logs", trial_id="lab",
                                     rate_factor=4.0, true_params="nominal"))  # fmt: skip
    assert outcome.exit_code == 0, outcome
    live = outcome.summaries["identify"]["final"]
    log = read_log(outcome.mcap)
    assert loads_vehicle(log.attachments[VEHICLE_ATTACHMENT]).name == "labauv"
    shutil.move(folder, tmp_path / "elsewhere")
    replay_matches_live(outcome.mcap, live)


@pytest.mark.realtime
def test_envelope_override_aborts_the_trial_with_a_nonzero_exit(sway_profile, tmp_path):
    spec = TrialSpec(
        profile=sway_profile, out_dir=tmp_path, trial_id="abort-t", rate_factor=4.0,
        envelope=("vdot=1e-3",), rrd=False,
    )  # fmt: skip
    outcome = launch_trial(spec)
    assert outcome.exit_code == 3 and outcome.codes["player"] == 3
    assert "envelope breached" in outcome.message
    log = read_log(tmp_path / "abort-t.mcap")
    events = [m.decode().event for m in log.messages if m.kind == "trial"]
    assert events == ["start", "aborted"]
    assert log.metadata["trial_aborted"]["reason"].startswith("envelope breached")


# --------------------------------------------------------------------------------------
# 6-DOF: one trial of a 60 s four-fin APRBS at 4x real time with prior-drawn true
# parameters, run once by the command a user types and reused by the tests below


@pytest.fixture(scope="module")
def sixdof_trial(tmp_path_factory):
    """``auv-excite trial --profile P6.json --rate-factor 4 --true-params prior --seed 3``
    (the README's 6-DOF result) in a fresh interpreter; returns the completed process, the
    nodes' summaries, the output folder and the profile's number of commands."""
    m = build_model("6dof")
    t = time_grid(60.0, 0.05)
    u = standard_input("aprbs", m, t, rng=0)  # as `auv-excite signal aprbs --model 6dof --seed 0`
    out = tmp_path_factory.mktemp("sixdof")
    profile = out / "6dof-aprbs.json"
    save_profile(
        profile_from_input(m, u, 0.05, name="6dof-aprbs", design={"kind": "aprbs"}), profile
    )
    res = _cli(
        "trial", "--profile", profile, "--rate-factor", "4", "--true-params", "prior",
        "--seed", "3", "--out", out, "--trial-id", "sixdof-t", timeout=900,
    )  # fmt: skip
    summaries = {}
    for name in ("identify", "sim", "player"):
        path = out / f"sixdof-t.{name}.out"
        lines = path.read_text().splitlines() if path.is_file() else []
        found = [ln[len(SUMMARY_PREFIX) :] for ln in lines if ln.startswith(SUMMARY_PREFIX)]
        summaries[name] = json.loads(found[-1]) if found else None
    return res, summaries, out, len(t)


@pytest.mark.slow
@pytest.mark.realtime
def test_sixdof_trial_completes_and_estimates_within_three_crlb(sixdof_trial):
    res, summaries, out, _ = sixdof_trial
    assert res.returncode == 0, res.stdout + res.stderr
    assert "trial sixdof-t: trial completed" in res.stdout
    assert {n: s and s["exit_code"] for n, s in summaries.items()} == dict.fromkeys(
        ("identify", "sim", "player"), 0
    )
    assert summaries["player"]["event"] == "end"
    # the final estimate and the truth as the log records them, not the printed table
    log = read_log(out / "sixdof-t.mcap")
    finals = [e for e in log.decoded("estimate") if e.final and e.source == "live"]
    assert len(finals) == 1
    theta = [x.theta for x in log.decoded("truth") if x.trial_id == "sixdof-t" and x.theta]
    assert theta and all(th == theta[0] for th in theta)
    truth = theta[0]
    assert truth == summaries["sim"]["theta_true"] == summaries["identify"]["theta_true"]
    params = finals[0].parameters
    assert sorted(p.name for p in params) == sorted(truth) and len(params) == 30
    z = {p.name: (p.estimate - truth[p.name]) / p.crlb_std for p in params}
    within = [name for name, v in z.items() if abs(v) <= 3.0]
    assert len(within) >= 0.9 * len(params), {n: round(v, 2) for n, v in z.items()}


@pytest.mark.slow
@pytest.mark.realtime
def test_sixdof_trial_log_passes_independent_checks_and_has_no_gaps(sixdof_trial):
    res, summaries, out, n_commands = sixdof_trial
    assert res.returncode == 0, res.stdout + res.stderr
    ident = summaries["identify"]
    assert Path(ident["mcap"]) == out / "sixdof-t.mcap" and Path(ident["rrd"]).is_file()
    log = check_trial_log(ident["mcap"], ident["rrd"], ident, "6dof-aprbs", n_commands)
    assert log.metadata["trial"]["model"] == "6dof"


def _rrd_components(rrd) -> dict[str, set[str]]:
    from rerun.chunk import RrdReader

    out: dict[str, set[str]] = {}
    for chunk in RrdReader(rrd).stream().to_chunks():
        out.setdefault(chunk.entity_path, set()).update(chunk.to_record_batch().schema.names)
    return out


@pytest.mark.slow
@pytest.mark.realtime
def test_sixdof_log_opens_natively_in_rerun_as_transforms_poses_and_events(sixdof_trial, tmp_path):
    # rerun's own MCAP import (a reader this project did not write) turns the Foxglove
    # channels into a transform tree, poses and a text log, not raw blobs.
    res, summaries, out, _ = sixdof_trial
    assert res.returncode == 0, res.stdout + res.stderr
    mcap = summaries["identify"]["mcap"]
    log = read_log(mcap)
    n_truth = sum(1 for x in log.decoded("truth") if x.trial_id == "sixdof-t")
    assert log.other_channels[POSE_TOPIC] == n_truth
    assert log.other_channels[TF_TOPIC] == n_truth + 2  # and the two fixed frames
    rrd = tmp_path / "converted.rrd"
    run = subprocess.run([_rerun(), "mcap", "convert", str(mcap), "-o", str(rrd)],
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert run.returncode == 0, run.stderr
    comps = _rrd_components(rrd)
    assert {"Transform3D:translation", "Transform3D:quaternion",
            "Transform3D:child_frame"} <= comps["/tf"]  # fmt: skip
    assert "InstancePoses3D:translations" in comps[POSE_TOPIC]
    assert "TextLog:text" in comps[EVENTS_TOPIC]


@pytest.mark.slow
@pytest.mark.realtime
def test_sixdof_replay_cli_reproduces_the_live_final_estimate(sixdof_trial):
    res, summaries, _, _ = sixdof_trial
    assert res.returncode == 0, res.stdout + res.stderr
    live = summaries["identify"]["final"]
    doc = replay_matches_live(summaries["identify"]["mcap"], live)
    assert len(doc["parameters"]) == 30


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("rate_factor", 0.0, r"rate_factor must be a number in \[0.001, 1000\]"),
        ("rate_factor", float("nan"), "rate_factor"),
        # the nodes' own limit: refused here, not once the simulator process starts
        ("rate_factor", 5000.0, r"\[0.001, 1000\] \[x real time\], got 5000"),
        ("snr", -1.0, "snr"),
        ("rolling_period", -1.0, "rolling_period: expected a finite number >= 0"),
        ("true_params", "truth", "'nominal' or 'prior'"),
        ("seed", -2, "seed: expected an integer >= 0"),
    ],
)
def test_trial_spec_refuses_bad_settings_before_any_node_starts(field, value, message):
    from auv_excite.core.errors import AuvExciteError

    with pytest.raises(AuvExciteError, match=message):
        TrialSpec(profile="p.json", **{field: value})


def test_default_profile_is_the_shipped_robust_design_of_the_model():
    from auv_excite.cli.trial import _shipped_profile

    assert _shipped_profile(None).name == "sway-robust.json"
    assert _shipped_profile("sway").name == "sway-robust.json"
    assert _shipped_profile("6dof").name == "6dof-robust.json"


def test_missing_profile_is_exit_2_with_its_name(tmp_path):
    res = _cli("trial", "--profile", str(tmp_path / "nope.json"), timeout=120)
    assert res.returncode == 2
    assert "nope.json" in res.stderr and "cannot be read" in res.stderr


def test_replay_of_a_missing_or_foreign_file_is_exit_2(tmp_path):
    other = tmp_path / "notes.mcap"
    other.write_text("not an MCAP file")
    for path in (tmp_path / "nope.mcap", other):
        res = _cli("replay", str(path), timeout=120)
        assert res.returncode == 2, res.stderr
        assert path.name in res.stderr


def test_a_misspelt_envelope_is_refused_before_any_node_starts(tmp_path):
    from auv_excite.cli.trial import _shipped_profile
    from auv_excite.core.errors import AuvExciteError

    spec = TrialSpec(profile=_shipped_profile("sway"), out_dir=tmp_path, envelope=("vdt=0.1",))
    with pytest.raises(AuvExciteError, match=r"unknown output\(s\) \['vdt'\]"):
        launch_trial(spec)
    assert not any(tmp_path.iterdir())  # no node ran, no log was started


def test_a_trial_id_whose_log_exists_is_refused_before_any_node_starts(sway_profile, tmp_path):
    from auv_excite.core.errors import AuvExciteError

    old = tmp_path / "t1.mcap"
    old.write_bytes(b"the first trial's log")
    with pytest.raises(AuvExciteError, match="t1.mcap exists and a trial never overwrites"):
        launch_trial(TrialSpec(profile=sway_profile, out_dir=tmp_path, trial_id="t1"))
    assert old.read_bytes() == b"the first trial's log"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t1.mcap"]  # no node output either


def test_default_trial_ids_of_one_second_do_not_collide(tmp_path, monkeypatch):
    import time

    from auv_excite.middleware.trial import _new_trial_id

    monkeypatch.setattr(time, "gmtime", lambda *a: time.struct_time((2026, 1, 2, 3, 4, 5, 0, 2, 0)))
    assert _new_trial_id(tmp_path) == "trial-20260102T030405Z"
    (tmp_path / "trial-20260102T030405Z.mcap").write_bytes(b"")
    assert _new_trial_id(tmp_path) == "trial-20260102T030405Z-2"


def test_main_job_checks_the_trial_options_before_the_crlb_comparison(capsys):
    from auv_excite.cli.main import main

    assert main(["run", "--rate-factor", "0"]) == 2
    cap = capsys.readouterr()
    assert "rate_factor must be a number" in cap.err and cap.out == ""  # no comparison ran
