"""The launcher end to end: ``auv-excite trial`` as three processes on loopback, then the
log checked with independent tools and replayed from the file alone."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from auv_excite import contract as c
from auv_excite.models import build_model
from auv_excite.profiles import profile_from_input, save_profile
from auv_excite.recording import read_log
from auv_excite.trial import TrialSpec, launch_trial

ROOT = Path(__file__).resolve().parent.parent
KEYS = c.Keys("hydrolab300")


def _rerun() -> str:
    return shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")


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
    log = read_log(outcome.mcap, validate_crcs=True)
    assert log.finished
    assert set(log.schemas.values()) == {"jsonschema"}
    counts = log.counts()
    assert {KEYS.cmd, KEYS.meas, KEYS.truth, KEYS.trial, KEYS.estimate} <= set(counts)
    for topic, s in log.sequence_gaps().items():
        assert s["missing"] == 0 and s["backwards"] == 0, (topic, s)
    assert counts[KEYS.cmd] == 240 + 1  # every command and the neutral end
    assert log.sequence_gaps()[KEYS.cmd]["first"] == 0
    meta = log.metadata["trial"]
    assert meta["profile_name"] == "sway-aprbs" and len(meta["profile_hash"]) == 64
    for cmd in (["mcap", "check", outcome.mcap], ["rrd", "verify", outcome.rrd]):
        res = subprocess.run([_rerun(), *cmd], capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stdout + res.stderr


@pytest.mark.realtime
def test_replay_cli_reproduces_the_live_final_estimate(sway_trial, tmp_path):
    outcome, _ = sway_trial
    rrd = tmp_path / "replay.rrd"
    res = subprocess.run(
        [sys.executable, "-m", "auv_excite.middleware_cli", "replay", outcome.mcap, "--json",
         "--rrd", str(rrd)],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["final"] is True and doc["source"] == "replay"
    assert [p["name"] for p in doc["parameters"]] == ["Yvdot", "Yv", "Yvv"]
    live = outcome.summaries["identify"]["final"]
    for a, b in zip(doc["parameters"], live["parameters"], strict=True):
        assert a["estimate"] == pytest.approx(b["estimate"], rel=1e-9, abs=0)
        assert a["crlb_std"] == pytest.approx(b["crlb_std"], rel=1e-9, abs=0)
    assert doc["max_relative_difference"] <= 1e-9
    assert doc["n_samples"] == live["n_samples"]
    # the estimate message and replay --json share one shape
    assert set(live) <= set(doc)
    check = subprocess.run([_rerun(), "rrd", "verify", str(rrd)], capture_output=True, timeout=120)
    assert check.returncode == 0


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
