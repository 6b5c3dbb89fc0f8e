"""Nodes as separate processes: clean exit on SIGINT and SIGTERM (the player mid-trial:
neutral command, ``aborted`` announcement, exit 0), an identifier SIGKILLed mid-trial
leaves a log that replay recovers, a simulator killed mid-trial makes the player abort
within its timeout."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from auv_excite.middleware import contract as c
from auv_excite.middleware.nodes import (
    NodeExit,
    PlayerConfig,
    PlayPlan,
    SimConfig,
    run_player,
    run_sim,
)
from auv_excite.middleware.nodes.common import SUMMARY_PREFIX
from auv_excite.middleware.recording import read_log
from auv_excite.middleware.replay import replay_log
from auv_excite.middleware.zenoh_config import free_tcp_ports, mesh, open_session
from auv_excite.models import build_model

KEYS = c.Keys("hydrolab300")
ROOT = Path(__file__).resolve().parent.parent
SIGMA = "v=2e-4,vdot=5e-4"


def sway_plan(duration: float) -> PlayPlan:
    from auv_excite.signals.aprbs import random_aprbs

    m = build_model("sway")
    t = np.arange(0.0, duration, 0.05)
    u = random_aprbs(t, -np.deg2rad(10), np.deg2rad(10), 0.5, channels=1, rng=3)
    return PlayPlan(
        "sig-test", "0" * 64, "sway", "hydrolab300", m.input_names, m.parameter_names,
        0.05, u, m.input_lower, m.input_upper,
    )  # fmt: skip


def start_node(name, settings, *args, out=None):
    cmd = [sys.executable, "-m", "auv_excite.cli.middleware", "node", name, *args]
    for ep in settings.listen:
        cmd += ["--listen", ep]
    for ep in settings.connect:
        cmd += ["--connect", ep]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(cmd, stdout=out or subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)  # fmt: skip


def wait_alive(session, name, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for reply in session.liveliness().get(KEYS.node(name), timeout=0.5):
            if reply.ok is not None:
                return True
        time.sleep(0.1)
    return False


def summary_of(stdout: str) -> dict:
    import json

    lines = [ln for ln in stdout.splitlines() if ln.startswith(SUMMARY_PREFIX)]
    assert lines, f"no summary line in {stdout!r}"
    return json.loads(lines[-1][len(SUMMARY_PREFIX) :])


@pytest.mark.realtime
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("node", ["sim", "identify"])
def test_node_exits_cleanly_on_signal(node, sig, tmp_path):
    z_node, z_probe = mesh(free_tcp_ports(2))
    args = ["--sigma", SIGMA] if node == "sim" else ["--out", str(tmp_path), "--trial-id", "sig"]
    proc = start_node(node, z_node, *args)
    try:
        with open_session(z_probe) as probe:
            assert wait_alive(probe, "sim" if node == "sim" else "identifier")
            if node == "identify":  # give it something to record
                pub = probe.declare_publisher(KEYS.meas)
                for k in range(20):
                    m = c.Measurement(k, time.time_ns(), "", k, 0.05 * k, 0.05, {"v": 0.0},
                                      {"delta_r": 0.0})  # fmt: skip
                    pub.put(c.encode(m))
                time.sleep(0.5)
            t0 = time.monotonic()
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=20)
            elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-2000:]
    assert elapsed < 10.0
    s = summary_of(out)
    assert s["node"] == node and s["exit_code"] == 0
    if node == "identify":
        log = read_log(tmp_path / "sig.mcap")
        assert log.finished and log.counts()[KEYS.meas] == 20
    else:
        assert s["ticks"] > 0


@pytest.mark.realtime
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_player_stopped_mid_trial_aborts_it_cleanly(sig, tmp_path):
    from auv_excite.signals.profiles import profile_from_input, save_profile

    plan = sway_plan(30.0)  # far longer than the test: the signal lands mid-trial
    profile = save_profile(
        profile_from_input(build_model("sway"), plan.u, plan.sample_period, name="sig-player"),
        tmp_path / "sig-player.json",
    )
    z_play, z_sim, z_probe = mesh(free_tcp_ports(3))
    stop_sim = threading.Event()
    sim = threading.Thread(
        target=run_sim, args=(SimConfig(sigma={"v": 2e-4, "vdot": 5e-4}, zenoh=z_sim), stop_sim)
    )
    trials, cmds = [], []
    proc = None
    try:
        with open_session(z_probe) as probe:
            probe.declare_subscriber(KEYS.trial, lambda s: trials.append(s.payload.to_bytes()))
            probe.declare_subscriber(KEYS.cmd, lambda s: cmds.append(s.payload.to_bytes()))
            sim.start()
            assert wait_alive(probe, "sim")
            proc = start_node(
                "player", z_play, "--profile", str(profile), "--trial-id", "sig-player",
                "--envelope", "none", "--require", "sim", "--wait-timeout", "60",
            )  # fmt: skip
            assert wait_alive(probe, "player")
            deadline = time.monotonic() + 60
            while not trials and time.monotonic() < deadline and proc.poll() is None:
                time.sleep(0.05)
            assert trials, "the player never announced the trial"
            time.sleep(1.0)  # some commands played
            t0 = time.monotonic()
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=20)
            elapsed = time.monotonic() - t0
            deadline = time.monotonic() + 2.0  # its last messages may still be in flight
            while len(trials) < 2 and time.monotonic() < deadline:
                time.sleep(0.02)
            time.sleep(0.2)
    finally:
        stop_sim.set()
        if sim.is_alive():
            sim.join(30)
        if proc is not None and proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-2000:]
    assert elapsed < 10.0
    s = summary_of(out)
    assert s["node"] == "player" and s["exit_code"] == 0
    assert s["event"] == "aborted" and s["reason"] == "player stopped by signal"
    assert 0 < s["commands_sent"] < len(plan.u)
    announced = [c.decode("trial", t) for t in trials]
    assert [(t.event, t.trial_id) for t in announced] == [
        ("start", "sig-player"),
        ("aborted", "sig-player"),
    ]
    assert announced[1].reason == "player stopped by signal"
    assert announced[1].n_commands == s["commands_sent"]
    commands = [c.decode("cmd", m) for m in cmds]
    played = [m for m in commands if not m.neutral]
    assert len(played) == s["commands_sent"]
    assert commands[-1].neutral and all(m.neutral for m in commands[len(played) :])


@pytest.mark.realtime
def test_identifier_sigkilled_mid_trial_leaves_a_log_replay_recovers(tmp_path):
    z_id, z_sim, z_play = mesh(free_tcp_ports(3))
    proc = start_node(
        "identify", z_id, "--out", str(tmp_path), "--trial-id", "killed", "--no-rrd",
        "--rolling-period", "0",
    )  # fmt: skip
    stop_sim = threading.Event()
    sim = threading.Thread(
        target=run_sim,
        args=(SimConfig(rate_factor=2.0, sigma={"v": 2e-4, "vdot": 5e-4}, zenoh=z_sim), stop_sim),
    )
    sim.start()
    result = {}
    plan = sway_plan(20.0)
    cfg = PlayerConfig(plan, "killed", rate_factor=2.0, require=("sim", "identifier"), zenoh=z_play)
    player = threading.Thread(target=lambda: result.update(p=run_player(cfg, threading.Event())))
    try:
        player.start()
        path = tmp_path / "killed.mcap"
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:  # wait until a few seconds of the trial are on disk
            if path.exists() and path.stat().st_size > 20_000:
                break
            time.sleep(0.1)
        time.sleep(1.0)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        player.join(60)
    finally:
        stop_sim.set()
        sim.join(30)
        if proc.poll() is None:
            proc.kill()
    # a required node failed: the player stops the trial the safe way
    assert result["p"].event == "aborted" and "'identifier'" in result["p"].reason
    log = read_log(path)
    assert not log.finished and "not finished" in log.report()
    meas = [m.decode() for m in log.messages if m.kind == "meas"]
    trial_meas = [m for m in meas if m.trial_id == "killed"]
    assert len(trial_meas) > 40
    gaps = log.sequence_gaps()
    assert gaps[KEYS.meas]["missing"] == 0
    res = replay_log(path)
    assert res.live_final is None
    window = cfg.lead + plan.duration  # samples after the window are not estimation data
    assert res.estimate.n_samples == len({m.k for m in trial_meas if m.t < window - 1e-9})
    assert all(np.isfinite(p.estimate) for p in res.estimate.parameters)


@pytest.mark.realtime
def test_simulator_killed_mid_trial_makes_the_player_abort_within_its_timeout():
    z_sim, z_play, z_probe = mesh(free_tcp_ports(3))  # peers do not relay: a full mesh
    proc = start_node("sim", z_sim, "--sigma", SIGMA)
    result = {}
    cfg = PlayerConfig(sway_plan(60.0), "sim-killed", silence_timeout=1.0, zenoh=z_play)
    player = threading.Thread(target=lambda: result.update(p=run_player(cfg, threading.Event())))
    try:
        with open_session(z_probe) as probe:
            got = []
            probe.declare_subscriber(KEYS.trial, lambda s: got.append(1))
            player.start()
            deadline = time.monotonic() + 60
            while not got and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(1.0)
            t_kill = time.monotonic()
            proc.send_signal(signal.SIGKILL)
            player.join(30)
            elapsed = time.monotonic() - t_kill
    finally:
        if proc.poll() is None:
            proc.kill()
    p = result["p"]
    assert p.exit_code == NodeExit.ABORTED and p.event == "aborted"
    assert "liveliness lost" in p.reason or "no measurement" in p.reason
    assert elapsed < cfg.silence_timeout + 1.0


def test_a_node_that_hangs_after_a_stop_signal_writes_its_stacks_to_stderr():
    # A shutdown stuck somewhere (a Zenoh close, a join) says where before it is killed.
    child = (
        "import threading, time\n"
        "from auv_excite.middleware.nodes import common\n"
        "stop = threading.Event()\n"
        "common.install_stop_handlers(stop, stacks_after=0.5)\n"
        "print('ready', flush=True)\n"
        "def hang_in_shutdown():\n"
        "    time.sleep(3.0)\n"
        "stop.wait(60)\n"
        "hang_in_shutdown()\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)  # fmt: skip
    try:
        assert proc.stdout.readline().strip() == "ready"
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)  # a second signal (Ctrl-C after SIGTERM) is harmless
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "hang_in_shutdown" in err and "Timeout (0:00:00.500000)!" in err, err
