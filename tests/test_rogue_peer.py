"""A trial nobody can crash, hijack or fool: the three nodes as separate processes on a
loopback mesh (scouting off), and a fourth, rogue peer (tests/rogue_peer.py) that sends
400-digit integers on every key, a start for another trial, forged commands, an end and
measurements for the running one, a forged final estimate, and a 3 s flood of invalid
payloads."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from auv_excite.middleware import contract as c
from auv_excite.middleware.nodes.player import plan_from_profile
from auv_excite.middleware.nodes.sim import noise_sigma_for_profile
from auv_excite.middleware.recording import read_log
from auv_excite.middleware.replay import replay_log
from auv_excite.middleware.trial import _summary, _zenoh_args, node_command
from auv_excite.middleware.zenoh_config import free_tcp_ports, mesh
from auv_excite.models import build_model

ROGUE = Path(__file__).with_name("rogue_peer.py")
RATE = 1.0


@pytest.fixture(scope="module")
def profile(tmp_path_factory):
    path = tmp_path_factory.mktemp("profile") / "p.json"
    subprocess.run(
        [sys.executable, "-m", "auv_excite.cli.main", "signal", "aprbs", "--model", "sway",
         "--duration", "14", "--seed", "5", "--out", str(path)],
        check=True, capture_output=True,
    )  # fmt: skip
    return path


@pytest.mark.realtime
def test_a_rogue_peer_neither_crashes_nor_hijacks_nor_fools_the_trial(tmp_path, profile):
    plan = plan_from_profile(profile)
    model = build_model("sway")
    sigma = noise_sigma_for_profile(model, plan.u, plan.sample_period, model.theta_nominal, 30)
    z_id, z_sim, z_play, z_rogue = mesh(free_tcp_ports(4))
    tid = "t-rogue"
    cmds = {
        "identify": node_command("identify", "--trial-id", tid, "--out", str(tmp_path),
                                 "--no-rrd", "--rolling-period", "0", *_zenoh_args(z_id)),
        "sim": node_command("sim", "--rate-factor", repr(RATE), "--seed", "11",
                            "--sigma", ",".join(f"{k}={v!r}" for k, v in sigma.items()),
                            *_zenoh_args(z_sim)),
        "player": node_command("player", "--profile", str(profile), "--trial-id", tid,
                               "--rate-factor", repr(RATE), "--require", "sim,identifier",
                               *_zenoh_args(z_play)),
    }  # fmt: skip
    rogue_cfg = tmp_path / "rogue.json"
    rogue_cfg.write_text(json.dumps({
        "vehicle": "hydrolab300", "trial_id": tid, "flood_s": 3.0,
        "listen": list(z_rogue.listen), "connect": list(z_rogue.connect),
    }))  # fmt: skip
    procs, files = {}, {}
    try:
        for name in ("identify", "sim", "player"):
            files[name] = (open(tmp_path / f"{name}.out", "w"), open(tmp_path / f"{name}.err", "w"))
            procs[name] = subprocess.Popen(cmds[name], stdout=files[name][0],
                                           stderr=files[name][1])  # fmt: skip
        rogue = subprocess.run(
            [sys.executable, str(ROGUE), str(rogue_cfg)], capture_output=True, text=True,
            timeout=120,
        )  # fmt: skip
        assert rogue.returncode == 0, rogue.stderr
        sent = json.loads(rogue.stdout.strip().splitlines()[-1])
        codes = {n: procs[n].wait(timeout=120) for n in ("player", "identify")}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
        for p in procs.values():
            p.wait(timeout=30)
        for fo, fe in files.values():
            fo.close()
            fe.close()
    summaries = {n: _summary(tmp_path / f"{n}.out") for n in procs}
    err = {n: (tmp_path / f"{n}.err").read_text()[-2000:] for n in procs}
    assert sent["flood"] > 10_000, sent  # the flood happened
    # every node survived, the player finished without abort
    assert codes == {"player": 0, "identify": 0}, (codes, summaries, err)
    assert procs["sim"].returncode == 0, err["sim"]
    assert summaries["player"]["event"] == "end", summaries["player"]
    assert summaries["sim"]["refused_starts"] >= 1
    # the forged commands (delta_r 0.3 rad) were never applied
    log = read_log(tmp_path / f"{tid}.mcap")
    meas = [m for m in log.decoded("meas") if m.trial_id == tid]
    assert all(abs(m.u_applied["delta_r"] - 0.3) > 1e-9 for m in meas)
    # the forged measurements were refused by the player (source) and the identifier
    assert summaries["player"]["refused"][c.Keys().meas].get("source", 0) >= 20
    assert summaries["identify"]["refused"][c.Keys().meas].get("ownership", 0) >= 20
    assert all(m.k < 1000 for m in meas)
    # the identifier was not fooled: its own final, on >= 99 % of the planned samples
    final = summaries["identify"]["final"]
    assert final["message"] != "forged" and final["source"] == "live"
    planned = round((plan.duration + 0.25) / plan.sample_period)
    assert final["n_samples"] >= 0.99 * planned, final
    for p in final["parameters"]:
        truth = dict(zip(model.parameter_names, model.theta_nominal, strict=True))[p["name"]]
        assert abs(p["estimate"] - truth) <= 3 * p["crlb_std"], p
    # the vehicle kept publishing: no gap longer than 2 sample periods in its stamps
    stamps = np.array([m.stamp_ns for m in meas]) / 1e9
    gaps = np.diff(stamps)
    limit = 2 * plan.sample_period / RATE
    late = [(int(i), round(float(g), 3)) for i, g in enumerate(gaps) if g > limit]
    assert not late, (late, sent)
    assert [m.k for m in meas] == list(range(len(meas)))
    # the forged estimate is kept as a refusal, not as the trial's estimate
    refused = [r for r in log.decoded("errors") if r.reason == "ownership"]
    assert any(r.key == c.Keys().estimate for r in refused)
    assert all(e.message != "forged" for e in log.decoded("estimate"))
    # replay from the log alone gives the live final estimate
    res = replay_log(tmp_path / f"{tid}.mcap")
    assert res.max_relative_difference is not None and res.max_relative_difference <= 1e-9
