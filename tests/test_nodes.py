"""The three nodes run in threads of this process, each with its own Zenoh session on its
own loopback port (multicast scouting off): a whole trial, clipping, envelope abort,
and a flood of malformed payloads."""

import dataclasses
import json
import logging
import queue
import threading
import time

import numpy as np
import pytest

from auv_excite.middleware import contract as c
from auv_excite.middleware.nodes import (
    IdentifierConfig,
    NodeExit,
    PlayerConfig,
    PlayPlan,
    SimConfig,
    run_identifier,
    run_player,
    run_sim,
)
from auv_excite.middleware.nodes.common import SeqPublisher
from auv_excite.middleware.recording import read_log
from auv_excite.middleware.replay import replay_log
from auv_excite.middleware.zenoh_config import free_tcp_ports, mesh, open_session
from auv_excite.models import build_model

KEYS = c.Keys("hydrolab300")
SIGMA = {"v": 2e-4, "vdot": 5e-4}


def sway_plan(duration=6.0, seed=1, dt=0.05) -> PlayPlan:
    from auv_excite.signals.aprbs import random_aprbs

    m = build_model("sway")
    t = np.arange(0.0, duration, dt)
    u = random_aprbs(t, -np.deg2rad(10), np.deg2rad(10), 0.5, channels=1, rng=seed)
    return PlayPlan(
        "test-aprbs", "0" * 64, "sway", "hydrolab300", m.input_names, m.parameter_names,
        dt, u, m.input_lower, m.input_upper, {"criterion": "A", "seed": seed},
    )  # fmt: skip


class Node(threading.Thread):
    """Runs a node's run() in a thread and keeps its summary."""

    def __init__(self, fn, config, stop=None):
        super().__init__(daemon=True)
        self.fn, self.config = fn, config
        self.stop = stop or threading.Event()
        self.summary = None
        self.error = None

    def run(self):
        try:
            self.summary = self.fn(self.config, self.stop)
        except BaseException as exc:  # reported by the test
            self.error = exc

    def finish(self, timeout=60):
        self.stop.set()
        self.join(timeout)
        assert not self.is_alive(), f"{self.fn.__name__} did not stop"
        assert self.error is None, self.error
        return self.summary


def wait_for_commands(probe, trial_id: str, n: int, timeout: float = 90.0) -> int:
    """Wait until the probe has seen ``n`` commands of ``trial_id``; returns how many."""
    seen, deadline = 0, time.monotonic() + timeout
    while seen < n and time.monotonic() < deadline:
        seen += sum(m.trial_id == trial_id for m in probe.messages(KEYS.cmd, "cmd"))
        time.sleep(0.02)
    assert seen >= n, f"only {seen} commands of {trial_id!r} within {timeout} s"
    return seen


def _play_and_listen(config, z_probe, sim):
    """Run the player to its end with a probe on ``cmd`` and ``trial``; stops ``sim``.
    Returns the player's summary and the commands and trial messages the probe got."""
    probe = Probe(z_probe, [KEYS.cmd, KEYS.trial])
    try:
        player = run_player(config, threading.Event())
        time.sleep(0.3)
        return player, probe.messages(KEYS.cmd, "cmd"), probe.messages(KEYS.trial, "trial")
    finally:
        probe.close()
        sim.finish()


class Probe:
    """A plain session that listens on keys and can publish raw payloads."""

    def __init__(self, settings, keys):
        self.session = open_session(settings)
        self.got = {k: queue.Queue() for k in keys}
        self.subs = [
            self.session.declare_subscriber(k, lambda s, k=k: self.got[k].put(s.payload.to_bytes()))
            for k in keys
        ]

    def messages(self, key, kind):
        """Valid messages received so far (the fuzz test's own garbage is skipped)."""
        out = []
        while not self.got[key].empty():
            try:
                out.append(c.decode(kind, self.got[key].get()))
            except c.ContractError:
                pass
        return out

    def close(self):
        self.session.close()


@pytest.mark.realtime
def test_trial_in_process_records_estimates_and_replays_identically(tmp_path):
    z_id, z_sim, z_play = mesh(free_tcp_ports(3))
    plan = sway_plan(duration=8.0)
    ident = Node(
        run_identifier,
        IdentifierConfig(trial_id="t-inproc", out_dir=tmp_path, rolling_period=3.0, zenoh=z_id),
    )
    sim = Node(
        run_sim,
        SimConfig(rate_factor=4.0, sigma=SIGMA, true_params="prior", seed=7, zenoh=z_sim),
    )
    ident.start()
    sim.start()
    player = run_player(
        PlayerConfig(
            plan, "t-inproc", rate_factor=4.0, require=("sim", "identifier"), zenoh=z_play
        ),
        threading.Event(),
    )
    assert player.exit_code == NodeExit.OK and player.event == "end", player
    assert player.commands_sent == len(plan.u)
    ident.join(120)
    summary = ident.finish()
    sim_summary = sim.finish()
    assert summary.exit_code == 0 and summary.final is not None
    assert summary.rolling_estimates >= 1
    assert summary.refused == {} and summary.dropped == 0
    # Every recorded stream is gap-free after the identifier joined.
    for stream, counts in summary.sequences.items():
        assert counts["missing"] == 0 and counts["backwards"] == 0, (stream, counts)

    log = read_log(tmp_path / "t-inproc.mcap", validate_crcs=True)
    assert log.finished
    # the contract's channels carry JSON Schemas; the Foxglove-native ones protobuf
    assert {e for t, e in log.schemas.items() if t not in log.other_channels} == {"jsonschema"}
    assert {log.schemas[t] for t in log.other_channels} == {"protobuf"}
    assert log.metadata["trial"]["profile_name"] == "test-aprbs"
    assert log.metadata["trial"]["design.criterion"] == "A"
    assert log.counts()[KEYS.cmd] == len(plan.u) + 1  # the profile and the neutral end
    # Replay from the file alone gives the live numbers.
    res = replay_log(tmp_path / "t-inproc.mcap")
    assert res.live_final is not None and res.max_relative_difference <= 1e-9
    # Truth in 3 sigma (sway: all three parameters).
    truth = sim_summary.theta_true
    for p in res.estimate.parameters:
        assert abs(p.estimate - truth[p.name]) <= 3 * p.crlb_std, (p, truth[p.name])
    assert (tmp_path / "t-inproc.rrd").stat().st_size > 0


def test_sim_clips_commands_beyond_the_fin_limits_and_says_so():
    z_sim, z_probe = mesh(free_tcp_ports(2))
    sim = Node(run_sim, SimConfig(rate_factor=10.0, zenoh=z_sim, rate_limit=np.deg2rad(20)))
    sim.start()
    probe = Probe(z_probe, [KEYS.meas])
    try:
        deadline = time.monotonic() + 30
        while probe.got[KEYS.meas].empty() and time.monotonic() < deadline:
            time.sleep(0.05)
        pub = probe.session.declare_publisher(KEYS.cmd)
        limit = build_model("sway").input_upper[0]
        for i in range(30):
            pub.put(c.encode(c.Command(i, time.time_ns(), "", 0.0, {"delta_r": 3 * limit})))
            time.sleep(0.01)
        time.sleep(0.5)
        meas = probe.messages(KEYS.meas, "meas")
    finally:
        probe.close()
        summary = sim.finish()
    applied = [m for m in meas if m.cmd_seq >= 0]
    assert applied, "no measurement reflected the commands"
    assert all("delta_r" in m.clipped for m in applied)
    assert all(m.u_applied["delta_r"] <= limit + 1e-15 for m in applied)
    # 20 deg/s at dt = 0.05 s: the fin moves 1 deg per sample until it reaches the limit
    steps = np.diff([m.u_applied["delta_r"] for m in applied])
    assert np.max(steps) <= np.deg2rad(20) * 0.05 + 1e-12
    assert applied[-1].u_applied["delta_r"] == pytest.approx(limit)
    assert summary.clipped_samples >= len(applied)


@pytest.mark.realtime
def test_envelope_breach_aborts_with_neutral_fins_and_the_reason():
    z_sim, z_play, z_probe = mesh(free_tcp_ports(3))
    sim = Node(run_sim, SimConfig(rate_factor=4.0, sigma=SIGMA, zenoh=z_sim))
    sim.start()
    player, cmds, trials = _play_and_listen(
        PlayerConfig(sway_plan(), "t-env", rate_factor=4.0, envelope={"v": 1e-3}, zenoh=z_play),
        z_probe, sim,
    )  # fmt: skip
    assert player.exit_code == NodeExit.ABORTED and player.event == "aborted"
    assert "envelope breached" in player.reason and "|v" in player.reason
    assert player.commands_sent < len(sway_plan().u)
    assert [t.event for t in trials] == ["start", "aborted"]
    assert "envelope breached" in trials[-1].reason
    assert cmds[-1].neutral and cmds[-1].u == {"delta_r": 0.0}


def _malformed(kind: str, rng: np.random.Generator) -> bytes:
    """A payload that ``decode(kind)`` refuses: garbage, broken or wrongly typed JSON, and
    hostile JSON (integers of hundreds of digits, 1e400, deep nesting)."""
    good = {
        "seq": 1, "stamp_ns": 1, "trial_id": "x", "t": 0.0, "u": {"delta_r": 0.0}, "k": 0,
        "dt": 0.05, "y": {"v": 0.0}, "u_applied": {"delta_r": 0.0}, "x": {"v": 0.0},
        "event": "start", "final": True, "t_start": 0.0, "t_end": 1.0, "n_samples": 1,
        "parameters": [], "converged": True, "node": "n", "key": "k", "reason": "r",
        "detail": "d", "payload_b64": "", "payload_len": 0,
    }  # fmt: skip
    while True:
        choice = rng.integers(11)
        if choice == 0:
            payload = rng.bytes(int(rng.integers(0, 200)))
        elif choice == 1:
            payload = json.dumps(good).encode()[: int(rng.integers(1, 50))]
        elif choice == 2:
            d = dict(good)
            bad = ["x", None, [], {}, True, -5, 1e300]
            d[str(rng.choice(list(d)))] = bad[int(rng.integers(len(bad)))]
            payload = json.dumps(d).encode()
        elif choice == 3:
            d = dict(good)
            d.pop(str(rng.choice(["seq", "stamp_ns", "trial_id"])))
            payload = json.dumps(d).encode()
        elif choice == 4:
            payload = json.dumps(good).replace("0.05", "NaN").replace("1.0", "1e999").encode()
        elif choice == 5:
            payload = b"[" * int(rng.integers(1, 5000)) + b"]" * int(rng.integers(0, 3))
        elif choice == 6:
            payload = json.dumps({**good, "seq": int(rng.integers(-1000, 0))}).encode()
        elif choice == 7:
            payload = json.dumps([good, rng.integers(100).item()]).encode()
        elif choice == 8:  # an integer of hundreds of digits in any field
            name = str(rng.choice(list(good)))
            digits = "9" * int(rng.integers(20, 800))
            payload = json.dumps({**good, name: 0}).replace(f'"{name}": 0', f'"{name}": {digits}')
            payload = payload.encode()
        elif choice == 9:  # a number beyond the floats, or a fraction where an integer goes
            name = str(rng.choice(["t", "dt", "seq", "k", "stamp_ns", "n_samples"]))
            value = str(rng.choice(["1e400", "-1e999", "0.5", "3.25"]))
            payload = json.dumps({**good, name: 0}).replace(f'"{name}": 0', f'"{name}": {value}')
            payload = payload.encode()
        else:  # deep nesting inside a valid-looking message
            depth = int(rng.integers(9, 20000))
            payload = json.dumps({**good, "u": "@"}).replace('"@"', "[" * depth + "]" * depth)
            payload = payload.encode()
        try:
            c.decode(kind, payload)
        except c.ContractError:
            return payload


@pytest.mark.realtime
def test_ten_thousand_malformed_payloads_per_key_are_counted_and_stall_nothing(tmp_path):
    z_id, z_sim, z_play, z_fuzz = mesh(free_tcp_ports(4))
    stop_all = threading.Event()
    ident = Node(
        run_identifier,
        IdentifierConfig(trial_id="t-fuzz", out_dir=tmp_path, rolling_period=0, rrd=False,
                         zenoh=z_id),
    )  # fmt: skip
    sim = Node(run_sim, SimConfig(rate_factor=1.0, sigma=SIGMA, zenoh=z_sim))
    plan = sway_plan(duration=120.0)
    player = Node(
        run_player,
        PlayerConfig(plan, "t-fuzz", rate_factor=1.0, require=("sim", "identifier"),
                     silence_timeout=5.0, envelope={}, zenoh=z_play),
        stop_all,
    )  # fmt: skip
    fuzz_keys = {k: KEYS.key(k) for k in c.KINDS}
    n_per_key = 10_000
    rng = np.random.default_rng(2024)
    payloads = {k: [_malformed(k, rng) for _ in range(n_per_key)] for k in fuzz_keys}
    for n in (ident, sim, player):
        n.start()
    fz = Probe(z_fuzz, [KEYS.meas])
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # wait for the trial to be under way
            if any(m.trial_id == "t-fuzz" for m in fz.messages(KEYS.meas, "meas")):
                break
            time.sleep(0.05)
        import zenoh

        # BLOCK: the fuzzer waits when the links are full, so every payload is delivered
        # (Zenoh's default DROP would shed them at the source, before any node sees them).
        block = zenoh.CongestionControl.BLOCK
        pubs = {
            k: fz.session.declare_publisher(key, congestion_control=block)
            for k, key in fuzz_keys.items()
        }
        for i in range(n_per_key):
            for k, pub in pubs.items():
                pub.put(payloads[k][i])
            if i % 500 == 0:
                time.sleep(0.02)  # let the nodes breathe; nothing here may block them
        time.sleep(2.0)
        before = len(fz.messages(KEYS.meas, "meas"))
        time.sleep(0.5)
        after = len(fz.messages(KEYS.meas, "meas"))
    finally:
        fz.close()
    assert after > 0 and before >= 0, "the simulator stopped publishing during the flood"
    play = player.finish()
    id_summary = ident.finish()
    sim_summary = sim.finish()
    # The player was stopped by us, not by the flood.
    assert play.reason == "player stopped by signal", play.reason
    total = lambda refused, key: sum(refused.get(key, {}).values())  # noqa: E731
    assert total(sim_summary.refused, KEYS.cmd) + sim_summary.dropped >= n_per_key
    assert total(sim_summary.refused, KEYS.trial) + sim_summary.dropped >= n_per_key
    assert (
        total(sim_summary.refused, KEYS.cmd)
        + total(sim_summary.refused, KEYS.trial)
        + sim_summary.dropped
        == 2 * n_per_key
    )
    assert total(play.refused, KEYS.meas) + play.dropped == n_per_key
    refused_id = sum(total(id_summary.refused, key) for key in fuzz_keys.values())
    # the fuzzer's payloads carry no source info: its drops are those of the unknown source
    dropped_fuzz = sum(d.get("unknown", 0) for d in id_summary.drops.values())
    assert refused_id + dropped_fuzz == len(fuzz_keys) * n_per_key
    log = read_log(tmp_path / "t-fuzz.mcap")
    assert log.finished
    # every refused payload kept raw (the errors channel also carries the other nodes'
    # reports, published on the bus, and the identifier's account of what it lost)
    own = [r for r in log.decoded("errors") if r.node == "identifier"]
    assert sum(r.reason not in ("dropped", "lost") for r in own) == refused_id


def test_replay_publish_republishes_the_log_on_its_timing_faster(tmp_path):
    from auv_excite.middleware.recording import McapRecorder
    from auv_excite.middleware.replay import publish_log

    path = tmp_path / "pub.mcap"
    with McapRecorder(path, KEYS) as rec:
        for k in range(40):  # 40 samples 50 ms apart: 1.95 s of log
            m = c.Measurement(k, 10**18 + k, "", k, 0.05 * k, 0.05, {"v": 0.0}, {"delta_r": 0.0})
            rec.write(KEYS.meas, c.encode(m), log_time_ns=10**18 + k * 50_000_000,
                      publish_time_ns=m.stamp_ns, seq=k)  # fmt: skip
    z_pub, z_probe = mesh(free_tcp_ports(2))
    probe = Probe(z_probe, [KEYS.meas])
    try:
        time.sleep(0.3)
        t0 = time.monotonic()
        n = publish_log(read_log(path), z_pub, rate_factor=4.0)
        elapsed = time.monotonic() - t0
        time.sleep(0.3)
        got = probe.messages(KEYS.meas, "meas")
    finally:
        probe.close()
    assert n == 40 and [m.k for m in got] == list(range(40))
    assert 1.95 / 4 <= elapsed < 1.95 / 4 + 1.0  # the original spacing, four times faster


@pytest.mark.realtime
def test_six_dof_sim_truth_carries_the_ned_position_for_the_review():
    # The review's 3-D pose comes from the truth state; without x, y, z it was pinned at the
    # origin. At trim the vehicle runs at 1.5 m/s along its heading (ψ = 0: north, +x).
    z_sim, z_probe = mesh(free_tcp_ports(2))
    sim = Node(run_sim, SimConfig(model="6dof", rate_factor=10.0, zenoh=z_sim))
    sim.start()
    probe = Probe(z_probe, [KEYS.truth])
    try:
        deadline = time.monotonic() + 60
        truth = []
        while len(truth) < 40 and time.monotonic() < deadline:
            time.sleep(0.1)
            truth += probe.messages(KEYS.truth, "truth")
    finally:
        probe.close()
        sim.finish()
    assert len(truth) >= 40, "too few truth messages"
    first, last = truth[0], truth[-1]
    assert {"x", "y", "z", "phi", "theta", "psi"} <= set(last.x)
    speed = (last.x["x"] - first.x["x"]) / (last.t - first.t)
    assert speed == pytest.approx(1.5, rel=1e-3)
    assert abs(last.x["y"]) < 1e-6 and abs(last.x["z"]) < 1e-6


def test_an_unexpected_estimator_error_fails_the_final_estimate_and_keeps_the_worker(monkeypatch):
    # A bug in the estimator must not leave the identifier waiting for an estimate that
    # will never come (it waited until the launcher's deadline).
    import auv_excite.middleware.nodes.identifier as ident

    class Session:
        def declare_publisher(self, *args, **kwargs):
            return type("Pub", (), {"put": lambda self, payload: None})()

    calls = []

    def broken(model, data, nuisances=None):  # the signature of identify
        calls.append(data)
        raise RuntimeError("boom")

    monkeypatch.setattr(ident, "identify", broken)
    worker = ident._Estimator(Session(), KEYS, ident.Inbox(ring_size=10))
    worker.start()
    try:
        assert worker.submit(None, None, "rolling data", final=False)
        assert worker.submit(None, None, "final data", final=True)
        assert worker.final_failed.wait(10)
        assert calls == ["rolling data", "final data"] and worker.is_alive()
        assert worker.failures == [
            "rolling estimate failed: internal error RuntimeError: boom",
            "final estimate failed: internal error RuntimeError: boom",
        ]
    finally:
        worker.close()


def test_a_misspelt_output_in_sigma_or_envelope_is_refused():
    # Silently skipped, a typo left an output noise-free or the run without envelope.
    from auv_excite.core.errors import AuvExciteError

    with pytest.raises(AuvExciteError, match=r"unknown output\(s\) \['vdt'\].*\['v', 'vdot'\]"):
        SimConfig(sigma={"vdt": 1e-3})
    with pytest.raises(AuvExciteError, match=r"unknown output\(s\) \['vdt'\]"):
        PlayerConfig(plan=sway_plan(), trial_id="t", envelope={"vdt": 0.1})
    with pytest.raises(AuvExciteError, match="finite limit > 0"):
        PlayerConfig(plan=sway_plan(), trial_id="t", envelope={"vdot": -0.1})
    assert PlayerConfig(plan=sway_plan(), trial_id="t", envelope={"vdot": 0.1}).envelope


def test_default_envelope_leaves_out_outputs_the_plan_does_not_move():
    from auv_excite.middleware.nodes.player import default_envelope

    plan = sway_plan()
    quiet = dataclasses.replace(plan, u=np.zeros_like(plan.u))  # at rest nothing moves:
    # no limit of 0 to abort on the first noisy sample
    assert set(default_envelope(plan)) == {"v", "vdot"}
    assert default_envelope(quiet) == {}


def test_identifier_reviews_only_its_trial_and_survives_error_reports(review_spy):
    # An error report carries no trial_id; reading one crashed the identifier's loop.
    from auv_excite.middleware.nodes.identifier import _log_review

    review = review_spy()
    trial = c.Trial(0, 1, "tr", "start", channels=["delta_r"], identified=["Yv"])
    report = c.ErrorReport(0, 1, "sim", "auv/hydrolab300/cmd", "schema", "bad", "AAA=", 3)
    mine = c.Measurement(0, 1, "tr", 0, 0.0, 0.05, {"v": 0.0}, {"delta_r": 0.0})
    other = c.Measurement(1, 1, "", 0, 50.0, 0.05, {"v": 0.0}, {"delta_r": 0.0})
    for msg, kind in ((report, "errors"), (mine, "meas"), (other, "meas"), (trial, "trial")):
        _log_review(review, msg, None, kind)  # before its trial: nothing
        _log_review(review, msg, trial, kind)
    assert review.samples["outputs/v/measured"] == [(0.0, 0.0)]  # its measurement only
    # the refusal is an event of the review (once its trial is reviewed), then the start
    assert review.events == [
        "sim refused a payload on auv/hydrolab300/cmd (schema, 3 bytes): bad",
        "trial tr start",
    ]
    review.close()


def test_a_restarted_identifier_records_to_a_new_log_and_keeps_the_old(tmp_path):
    # A supervisor restarts `node identify --trial-id t1` after a crash: the node must come
    # up again (still identifying t1) without touching the first log.
    (z_id,) = mesh(free_tcp_ports(1))
    old = tmp_path / "t1.mcap"
    old.write_bytes(b"the first run's log")
    stop = threading.Event()
    stop.set()  # finish at once: only the files it opens matter here
    cfg = IdentifierConfig(trial_id="t1", out_dir=tmp_path, rolling_period=0, rrd=False,
                           zenoh=z_id)  # fmt: skip
    summary = run_identifier(cfg, stop)
    assert summary.mcap == str(tmp_path / "t1-2.mcap") and summary.trial_id == "t1"
    assert old.read_bytes() == b"the first run's log"
    assert read_log(tmp_path / "t1-2.mcap").finished


@pytest.mark.realtime
@pytest.mark.parametrize("how", ["exception", "thread killed"])
def test_a_player_whose_supervisor_dies_stops_the_trial_the_safe_way(monkeypatch, how):
    """The watcher thread is killed on purpose mid-trial: the player must not play on."""
    import ctypes

    from auv_excite.middleware.nodes import player as player_module

    original = player_module._Watcher._measurement
    calls = []

    def dying(self, item):
        calls.append(1)
        if len(calls) == 30:  # a second into the trial at 4x
            if how == "exception":
                raise RuntimeError("supervisor bug")
            ctypes.pythonapi.PyThreadState_SetAsyncExc(
                ctypes.c_ulong(threading.get_ident()), ctypes.py_object(SystemExit)
            )
        return original(self, item)

    monkeypatch.setattr(player_module._Watcher, "_measurement", dying)
    z_sim, z_play, z_probe = mesh(free_tcp_ports(3))
    sim = Node(run_sim, SimConfig(rate_factor=4.0, sigma=SIGMA, zenoh=z_sim))
    sim.start()
    player, cmds, trials = _play_and_listen(
        PlayerConfig(sway_plan(duration=20.0), "t-sup", rate_factor=4.0, zenoh=z_play),
        z_probe, sim,
    )  # fmt: skip
    assert player.exit_code == NodeExit.ABORTED and player.event == "aborted", player
    assert "supervisor" in player.reason, player.reason
    assert player.commands_sent < len(sway_plan(duration=20.0).u)
    assert [t.event for t in trials] == ["start", "aborted"]
    assert "supervisor" in trials[-1].reason
    assert cmds[-1].neutral and cmds[-1].u == {"delta_r": 0.0}


@pytest.mark.realtime
@pytest.mark.parametrize("ending", ["aborted", "killed"])
def test_replay_equals_live_for_an_aborted_and_a_killed_trial(tmp_path, ending):
    """The live final window ends where the trial stopped playing, and replay cuts the same."""
    import signal
    import subprocess

    from auv_excite.middleware.trial import _zenoh_args, node_command
    from auv_excite.signals.profiles import Profile, save_profile

    z_id, z_sim, z_play, z_probe = mesh(free_tcp_ports(4))
    tid = f"t-{ending}"
    ident = Node(run_identifier, IdentifierConfig(trial_id=tid, out_dir=tmp_path, rrd=False,
                                                  rolling_period=0, zenoh=z_id))  # fmt: skip
    sim = Node(run_sim, SimConfig(rate_factor=4.0, sigma=SIGMA, zenoh=z_sim))
    ident.start()
    sim.start()
    plan = sway_plan(duration=30.0)
    try:
        if ending == "aborted":
            player = run_player(
                PlayerConfig(plan, tid, rate_factor=4.0, require=("sim", "identifier"),
                             envelope={"v": 0.02}, zenoh=z_play),
                threading.Event(),
            )  # fmt: skip
            assert player.exit_code == NodeExit.ABORTED, player
        else:
            path = tmp_path / "p.json"
            t = np.arange(len(plan.u)) * plan.sample_period
            save_profile(Profile("sway", "hydrolab300", plan.sample_period, plan.channels, t,
                                 plan.u, name="killed"), path)  # fmt: skip
            proc = subprocess.Popen(
                node_command("player", "--profile", str(path), "--trial-id", tid,
                             "--rate-factor", "4", "--require", "sim,identifier",
                             "--envelope", "none", *_zenoh_args(z_play)),
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )  # fmt: skip
            probe = Probe(z_probe, [KEYS.cmd])
            try:
                wait_for_commands(probe, tid, 200)  # ten vehicle seconds into the trial
            finally:
                probe.close()
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        ident.join(60)
        summary = ident.finish()
    finally:
        sim.finish()
    assert summary.exit_code == 0 and summary.final is not None, summary
    n_live = summary.final["n_samples"]
    assert n_live < round(plan.duration / plan.sample_period)  # cut where it stopped
    assert "window cut short" in summary.final["message"]
    res = replay_log(tmp_path / f"{tid}.mcap")
    assert res.estimate.n_samples == n_live
    assert res.max_relative_difference is not None and res.max_relative_difference <= 1e-9


@pytest.mark.realtime
def test_an_identifier_that_misses_the_start_and_gets_no_answer_exits_4_with_the_reason(
    tmp_path,
):
    z_id, z_probe = mesh(free_tcp_ports(2))
    ident = Node(
        run_identifier,
        IdentifierConfig(
            trial_id="t-late", out_dir=tmp_path, rrd=False, start_timeout=1.5, zenoh=z_id
        ),
    )
    ident.start()  # fmt: skip
    probe = Probe(z_probe, [])
    try:
        pub = probe.session.declare_publisher(KEYS.meas)
        deadline = time.monotonic() + 60
        k = 0
        while ident.is_alive() and time.monotonic() < deadline:
            m = c.Measurement(k, time.time_ns(), "t-late", k + 100, (k + 100) * 0.05, 0.05,
                              {"v": 0.0, "vdot": 0.0}, {"delta_r": 0.0})  # fmt: skip
            pub.put(c.encode(m))
            k += 1
            time.sleep(0.05)
        summary = ident.finish()
    finally:
        probe.close()
    assert summary.exit_code == NodeExit.NOT_READY, summary
    assert "never its start" in summary.message and "t-late" in summary.message
    assert summary.final is None


@pytest.fixture
def small_disk(tmp_path):
    """A 160 KiB tmpfs (root only; skipped where mounting is not allowed)."""
    import subprocess

    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=160k", "tmpfs", str(mnt)],
                       capture_output=True)  # fmt: skip
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


@pytest.mark.realtime
def test_a_full_disk_stops_the_review_first_then_exits_6_and_the_player_aborts(small_disk):
    z_id, z_sim, z_play = mesh(free_tcp_ports(3))
    ident = Node(run_identifier, IdentifierConfig(
        trial_id="t-disk", out_dir=small_disk, rrd=True, rolling_period=0,
        disk_reserve=100 * 1024, chunk_size=4096, flush_period=0.1, zenoh=z_id,
    ))  # fmt: skip
    sim = Node(run_sim, SimConfig(rate_factor=10.0, sigma=SIGMA, zenoh=z_sim))
    ident.start()
    sim.start()
    try:
        player = run_player(
            PlayerConfig(sway_plan(duration=300.0), "t-disk", rate_factor=10.0,
                         require=("sim", "identifier"), envelope={}, zenoh=z_play),
            threading.Event(),
        )  # fmt: skip
        ident.join(60)
        summary = ident.finish()
    finally:
        sim.finish()
    assert summary.exit_code == NodeExit.STORAGE, summary
    assert "cannot write the log" in summary.message and "t-disk.mcap" in summary.message
    assert summary.review_stopped.startswith("review stopped")  # the .rrd gave way first
    assert player.exit_code == NodeExit.ABORTED and "identifier" in player.reason, player
    log = read_log(small_disk / "t-disk.mcap")  # what reached the disk reads back
    assert log.counts()[KEYS.meas] > 0


@pytest.mark.realtime
def test_a_second_player_cannot_take_over_a_running_trial(tmp_path):
    """Player B starts while A's trial runs: the vehicle refuses B's start and B's commands,
    B aborts (the vehicle never joins its trial), A's trial ends normally and identifies."""
    z_id, z_sim, z_a, z_b, z_probe = mesh(free_tcp_ports(5))
    ident = Node(run_identifier, IdentifierConfig(trial_id="t-a", out_dir=tmp_path, rrd=False,
                                                  rolling_period=0, zenoh=z_id))  # fmt: skip
    sim = Node(run_sim, SimConfig(rate_factor=4.0, sigma=SIGMA, zenoh=z_sim))
    ident.start()
    sim.start()
    plan = sway_plan(duration=24.0)
    a = Node(run_player, PlayerConfig(plan, "t-a", rate_factor=4.0,
                                      require=("sim", "identifier"), zenoh=z_a))  # fmt: skip
    a.start()
    try:
        probe = Probe(z_probe, [KEYS.cmd])
        try:
            wait_for_commands(probe, "t-a", 40)  # A's trial is under way
        finally:
            probe.close()
        b = run_player(PlayerConfig(sway_plan(duration=24.0, seed=7), "t-b", rate_factor=4.0,
                                    envelope={}, zenoh=z_b), threading.Event())  # fmt: skip
        a.join(60)
        a_summary = a.summary
        ident.join(60)
        id_summary = ident.finish()
    finally:
        sim_summary = sim.finish()
    assert b.exit_code == NodeExit.ABORTED and "did not join trial 't-b'" in b.reason, b
    assert a_summary.exit_code == NodeExit.OK and a_summary.event == "end", a_summary
    assert a_summary.commands_sent == len(plan.u)
    assert sim_summary.refused_starts >= 1
    assert sum(sim_summary.refused.get(KEYS.cmd, {}).values()) >= 1  # B's commands
    assert id_summary.exit_code == 0 and id_summary.final is not None
    assert id_summary.final["n_samples"] == round((plan.duration + 0.25) / plan.sample_period)


@pytest.mark.realtime
def test_an_identifier_that_joins_late_recovers_the_start_from_the_player(tmp_path):
    """Started mid-trial, the identifier queries the player for the start it missed; with
    the first samples gone it cannot estimate, and says so with exit 1 (not 0, no hang)."""
    z_id, z_sim, z_play, z_probe = mesh(free_tcp_ports(4))
    sim = Node(run_sim, SimConfig(rate_factor=4.0, sigma=SIGMA, zenoh=z_sim))
    sim.start()
    player = Node(run_player, PlayerConfig(sway_plan(duration=40.0), "t-late2", rate_factor=4.0,
                                           envelope={}, zenoh=z_play))  # fmt: skip
    player.start()
    probe = Probe(z_probe, [KEYS.meas])
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if any(m.trial_id == "t-late2" for m in probe.messages(KEYS.meas, "meas")):
                break
            time.sleep(0.05)
        ident = Node(
            run_identifier,
            IdentifierConfig(
                trial_id="t-late2", out_dir=tmp_path, rrd=False, rolling_period=0, zenoh=z_id
            ),
        )
        ident.start()  # fmt: skip
        ident.join(60)
        summary = ident.finish()
        player.join(60)
    finally:
        probe.close()
        sim.finish()
    assert summary.trial_id == "t-late2"
    log = read_log(tmp_path / "t-late2.mcap")
    assert log.metadata["trial"]["trial_id"] == "t-late2"  # the start, recovered
    assert summary.exit_code == NodeExit.FAILED and "k = 0" in summary.message, summary
    assert player.summary.event == "end"


@pytest.mark.realtime
def test_the_vehicle_is_neutral_and_untagged_after_a_trial():
    """The neutral command and the end arrive in one tick: the vehicle must not keep the
    profile's last deflection, nor tag its samples with the finished trial, and it takes
    the closing neutral command as received, not as a refused one."""
    z_sim, z_play, z_probe = mesh(free_tcp_ports(3))
    sim = Node(run_sim, SimConfig(rate_factor=4.0, sigma=SIGMA, zenoh=z_sim))
    sim.start()
    plan = sway_plan(duration=6.0)
    assert abs(plan.u[-1, 0]) > 1e-3  # the profile ends deflected
    probe = Probe(z_probe, [KEYS.meas])
    try:
        player = run_player(PlayerConfig(plan, "t-end", rate_factor=4.0, envelope={},
                                         zenoh=z_play), threading.Event())  # fmt: skip
        time.sleep(0.5)  # eight vehicle periods after the end
        probe.messages(KEYS.meas, "meas")  # drop what came before
        time.sleep(0.5)
        after = probe.messages(KEYS.meas, "meas")
    finally:
        probe.close()
        summary = sim.finish()
    assert player.exit_code == NodeExit.OK and player.event == "end", player
    assert summary.refused == {}, summary.refused
    assert summary.commands == player.commands_sent + 1  # the profile and the neutral
    assert after, "no measurement after the trial"
    assert all(m.u_applied == {"delta_r": 0.0} for m in after), after[-1]
    assert all(m.trial_id == "" and m.cmd_seq == -1 for m in after), after[-1]


def _play_through_relay(ident, sim, player_config, queue_, pacer, relay, subs):
    """Start the identifier and simulator nodes, play ``player_config`` to its end, wait
    for the identifier; then stop the simulator, the relay's pacer thread (a None on its
    queue) and the relay. Returns the player's and the identifier's summaries."""
    ident.start()
    sim.start()
    try:
        player = run_player(player_config, threading.Event())
        ident.join(60)
        return player, ident.finish()
    finally:
        sim.finish()
        queue_.put(None)
        pacer.join(10)
        subs.clear()
        relay.close()


@pytest.mark.realtime
@pytest.mark.parametrize("hold, gap, grace", [(4, 0.8, 1.5), (40, 0.15, 0.2)])
def test_the_final_estimate_waits_for_a_vehicle_that_lags_behind_the_end(
    tmp_path, hold, gap, grace
):
    """A vehicle whose last samples come later than the end grace after the end message,
    but each within the grace of the one before, still has every sample in the final
    estimate: the grace counts from the latest sample, not from the end message. It waits
    END_GRACE_LIMIT graces at most: 40 samples 0.15 s apart outlast 20 × 0.2 s."""
    from auv_excite.middleware.nodes.identifier import END_GRACE_LIMIT

    z_id, z_sim, z_play, z_relay = mesh(free_tcp_ports(4))
    lagged, plan = c.Keys("lagged"), sway_plan(duration=3.0)
    n_window = round((0.25 + plan.duration) / plan.sample_period)
    late: queue.Queue = queue.Queue()
    relay = open_session(z_relay)  # relays with its own source info, as a bridge would
    pubs = {k: SeqPublisher(relay, key) for k, key in
            (("meas", KEYS.meas), ("cmd", lagged.cmd), ("trial", lagged.trial))}  # fmt: skip

    def forward(kind, payload):
        pubs[kind].put_payload(payload, c.decode(kind, payload).seq)

    def pace():  # one thread keeps the order; the window's last samples come gap s apart
        while (payload := late.get()) is not None:
            m = c.decode("meas", payload)
            if m.trial_id == "t-lag" and m.k >= n_window - hold:
                time.sleep(gap)
            forward("meas", payload)

    pacer = threading.Thread(target=pace, daemon=True)
    pacer.start()
    subs = [
        relay.declare_subscriber(lagged.meas, lambda s: late.put(s.payload.to_bytes())),
        *(relay.declare_subscriber(getattr(KEYS, k), lambda s, k=k: forward(
            k, s.payload.to_bytes())) for k in ("cmd", "trial")),
    ]  # fmt: skip
    ident = Node(
        run_identifier,
        IdentifierConfig(trial_id="t-lag", out_dir=tmp_path, rrd=False, rolling_period=0,
                         end_grace=grace, zenoh=z_id),
    )  # fmt: skip
    sim = Node(run_sim, SimConfig(rate_factor=4.0, sigma=SIGMA, key_vehicle="lagged",
                                  zenoh=z_sim))  # fmt: skip
    player, summary = _play_through_relay(
        ident, sim, PlayerConfig(plan, "t-lag", rate_factor=4.0, require=("identifier",),
                                 silence_timeout=30.0, lead=0.25, zenoh=z_play),
        late, pacer, relay, subs,
    )  # fmt: skip
    assert player.event == "end", player
    assert summary.exit_code == NodeExit.OK, summary
    if hold * gap < END_GRACE_LIMIT * grace:  # 3.2 s after the hold began, > the 1.5 s grace
        assert summary.final["n_samples"] == n_window
    else:  # the limit: made on what came, most of the held samples, not all
        assert n_window - hold < summary.final["n_samples"] < n_window


@pytest.mark.realtime
def test_a_vehicle_behind_the_player_tags_the_whole_window_before_letting_go():
    """The end comes while the vehicle is still early in the window (a simulator behind
    its player): it keeps tagging until the window the end closes (lead + commands sent)
    is complete, then lets go: exactly k = 0 … 44 for a 0.25 s lead and 40 commands."""
    z_sim, z_play, z_probe = mesh(free_tcp_ports(3))
    # one command only: a long command timeout, so a slow machine does not release it first
    sim = Node(run_sim, SimConfig(rate_factor=4.0, sigma=SIGMA, command_timeout=30.0,
                                  zenoh=z_sim))  # fmt: skip
    sim.start()
    probe = Probe(z_probe, [KEYS.meas])
    player = open_session(z_play)
    trial_pub, cmd_pub = SeqPublisher(player, KEYS.trial), SeqPublisher(player, KEYS.cmd)
    m = build_model("sway")
    fields = dict(model="sway", vehicle="hydrolab300", channels=["delta_r"],
                  identified=list(m.parameter_names), sample_period=0.05, duration=2.25,
                  lead=0.25, rate_factor=4.0, n_commands=40)  # fmt: skip
    try:
        deadline = time.monotonic() + 30
        while not probe.messages(KEYS.meas, "meas") and time.monotonic() < deadline:
            time.sleep(0.05)  # the vehicle is up
        trial_pub.put(c.Trial(*trial_pub.stamp(), "t-behind", "start", **fields))
        cmd_pub.put(c.Command(*cmd_pub.stamp(), "t-behind", 0.0, {"delta_r": 0.05}, False))
        time.sleep(0.1)  # about 8 samples in: the end claims all 40 commands were sent
        trial_pub.put(c.Trial(*trial_pub.stamp(), "t-behind", "end", **fields))
        got, deadline = [], time.monotonic() + 30
        while not any(x.trial_id == "" and x.k >= 45 for x in got) and time.monotonic() < deadline:
            time.sleep(0.1)  # until an untagged sample past the window came
            got += probe.messages(KEYS.meas, "meas")
    finally:
        probe.close()
        player.close()
        sim.finish()
    tagged = sorted(x.k for x in got if x.trial_id == "t-behind")
    assert tagged[-1] == 44 and tagged == list(range(tagged[0], 45))
    assert any(x.trial_id == "" for x in got if x.seq > max(y.seq for y in got if y.trial_id))


@pytest.mark.realtime
def test_the_owners_neutral_after_its_end_is_received_and_other_late_commands_refused():
    """The end overtakes the closing neutral commands (the trial key is read first): the
    owner's neutrals are counted as received (a player sends three before an abort); after
    the release, a neutral from another publisher and a deflection from the owner are
    refused, and the fins stay neutral. A trial released by its command timeout (a silent
    player) takes no neutral command afterwards."""
    z_sim, z_play, z_other, z_probe = mesh(free_tcp_ports(4))
    sim = Node(run_sim, SimConfig(rate_factor=4.0, sigma=SIGMA, zenoh=z_sim))
    sim.start()
    probe = Probe(z_probe, [KEYS.meas])
    owner, other = open_session(z_play), open_session(z_other)
    trial_pub, cmd_pub = SeqPublisher(owner, KEYS.trial), SeqPublisher(owner, KEYS.cmd)
    other_cmd = SeqPublisher(other, KEYS.cmd)
    m = build_model("sway")
    fields = dict(model="sway", vehicle="hydrolab300", channels=["delta_r"],
                  identified=list(m.parameter_names), sample_period=0.05, duration=0.3,
                  lead=0.05, rate_factor=4.0, n_commands=4)  # fmt: skip

    def until(pred, what):
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            got = probe.messages(KEYS.meas, "meas")
            if any(pred(x) for x in got):
                return got
            time.sleep(0.02)
        raise AssertionError(f"no measurement {what} within 30 s")

    try:
        until(lambda x: True, "at all")  # the vehicle is up
        # a player that falls silent: its trial is released by the command timeout (1 s)
        trial_pub.put(c.Trial(*trial_pub.stamp(), "t-gone", "start", **fields))
        cmd_pub.put(c.Command(*cmd_pub.stamp(), "t-gone", 0.0, {"delta_r": 0.05}))
        until(lambda x: x.trial_id == "t-gone", "of the first trial")
        until(lambda x: x.trial_id == "" and x.seq > 0, "untagged after the timeout")
        # a trial that ends: four commands, the end once the vehicle is past its window
        trial_pub.put(c.Trial(*trial_pub.stamp(), "t-late", "start", **fields))
        for i in range(4):
            cmd_pub.put(c.Command(*cmd_pub.stamp(), "t-late", 0.05 * i, {"delta_r": 0.05}))
        until(lambda x: x.trial_id == "t-late" and x.k >= 6, "past the window")
        trial_pub.put(c.Trial(*trial_pub.stamp(), "t-late", "end", **fields))
        until(lambda x: x.trial_id == "" and x.seq > 0, "untagged after the end")
        # both trials are released; now the commands that come after them
        for _ in range(2):
            cmd_pub.put(c.Command(*cmd_pub.stamp(), "t-late", 0.2, {"delta_r": 0.0}, True))
        other_cmd.put(c.Command(*other_cmd.stamp(), "t-late", 0.2, {"delta_r": 0.0}, True))
        cmd_pub.put(c.Command(*cmd_pub.stamp(), "t-late", 0.2, {"delta_r": 0.1}))
        cmd_pub.put(c.Command(*cmd_pub.stamp(), "t-gone", 0.05, {"delta_r": 0.0}, True))
        time.sleep(1.0)  # for the vehicle to read them
        probe.messages(KEYS.meas, "meas")  # drop what came before
        after = until(lambda x: True, "after the late commands")
    finally:
        probe.close()
        owner.close()
        other.close()
        summary = sim.finish()
    assert summary.commands == 7  # t-gone's, t-late's four and its owner's two neutrals
    assert summary.command_timeouts == 1
    assert summary.refused == {KEYS.cmd: {"ownership": 3}}, summary.refused
    assert all(x.u_applied == {"delta_r": 0.0} and x.trial_id == "" for x in after), after


@pytest.mark.realtime
@pytest.mark.parametrize("player", ["stalled", "gone", "token lost first"])
def test_a_player_silent_for_a_while_is_waited_for_and_one_gone_is_cut_at_its_last_command(
    tmp_path, player, caplog
):
    """The identifier hears the player through a relay that holds its commands from the
    50th on: for 2 s ("stalled", then everything, end included, comes) or for good ("gone",
    the end message too). Past ``player_timeout`` (1 s) the window is closed at the last
    command, provisionally: the stalled player speaks again within ``end_grace`` (3 s) and
    the final estimate has the whole window; the gone one does not, and the final estimate
    is made on the samples before its next command. "token lost first": the relay's player
    token goes away before the held messages come 0.5 s later (as Zenoh may deliver a
    declaration ahead of data); the window is still the whole trial."""
    caplog.set_level(logging.WARNING, logger="auv_excite.nodes.identifier")
    z_id, z_sim, z_play, z_relay = mesh(free_tcp_ports(4))
    quiet, plan, j = c.Keys("quiet"), sway_plan(duration=3.0), 50
    n_window = round((0.25 + plan.duration) / plan.sample_period)
    held: queue.Queue = queue.Queue()
    relay = open_session(z_relay)
    pubs = {k: SeqPublisher(relay, getattr(quiet, k)) for k in ("meas", "cmd", "trial")}
    token = relay.liveliness().declare_token(quiet.node("player"))

    def forward(kind, payload):
        pubs[kind].put_payload(payload, c.decode(kind, payload).seq)

    def pace():  # one thread keeps the order of commands and trial events
        holding = False
        while (got := held.get()) is not None:
            kind, payload = got
            msg = c.decode(kind, payload)
            if kind == "cmd" and msg.trial_id == "t-quiet" and not holding:
                if round(msg.t / plan.sample_period) >= j:
                    holding = True
                    if player == "stalled":
                        time.sleep(2.0)
                    if player == "token lost first":
                        token.undeclare()
                        time.sleep(0.5)
            if holding and player == "gone" and msg.trial_id == "t-quiet":
                continue
            forward(kind, payload)

    pacer = threading.Thread(target=pace, daemon=True)
    pacer.start()
    subs = [
        relay.declare_subscriber(KEYS.meas, lambda s: forward("meas", s.payload.to_bytes())),
        *(relay.declare_subscriber(getattr(KEYS, k), lambda s, k=k: held.put(
            (k, s.payload.to_bytes()))) for k in ("cmd", "trial")),
    ]  # fmt: skip
    ident = Node(
        run_identifier,
        IdentifierConfig(key_vehicle="quiet", trial_id="t-quiet", out_dir=tmp_path, rrd=False,
                         rolling_period=0, player_timeout=1.0, end_grace=3.0, zenoh=z_id),
    )  # fmt: skip
    sim = Node(run_sim, SimConfig(rate_factor=4.0, sigma=SIGMA, zenoh=z_sim))
    played, summary = _play_through_relay(
        ident, sim, PlayerConfig(plan, "t-quiet", rate_factor=4.0, require=("sim",),
                                 lead=0.25, zenoh=z_play),
        held, pacer, relay, subs,
    )  # fmt: skip
    assert played.event == "end", played
    assert summary.exit_code == NodeExit.OK, summary
    window = read_log(tmp_path / "t-quiet.mcap").metadata["trial_window"]
    said = caplog.text  # the closing the relay provoked did happen
    assert ("spoke again" in said) == (player == "stalled"), said
    assert ("player lost" in said) == (player == "token lost first"), said
    assert ("player silent" in said) == (player != "token lost first"), said
    if player != "gone":
        assert summary.final["n_samples"] == n_window
        assert window["reason"] == "" and "cut short" not in summary.final["message"]
    else:
        assert summary.final["n_samples"] == 5 + j  # the lead and commands 0 … j-1
        assert window["reason"].startswith("player silent")
        assert "window cut short" in summary.final["message"]


def test_the_inbox_counts_what_waits_on_some_keys_across_publishers():
    # The identifier judges a player silent only with none of its commands waiting.
    from auv_excite.middleware.nodes.common import Inbox, Item

    inbox = Inbox(ring_size=4, keys=[KEYS.cmd, KEYS.meas, KEYS.trial])
    for key, source in [(KEYS.cmd, "a:1"), (KEYS.meas, "v:1"), (KEYS.cmd, "b:1"),
                        (KEYS.meas, "v:1")]:  # fmt: skip
        inbox._put(Item(key, b"x", time.time_ns(), source))
    assert inbox.pending_on([KEYS.cmd]) == 2 and inbox.pending_on([KEYS.cmd, KEYS.trial]) == 2
    assert inbox.pending_on([KEYS.trial]) == 0 and inbox.pending() == 4
    assert [inbox.get_nowait().key for _ in range(3)] == [KEYS.cmd, KEYS.meas, KEYS.cmd]
    assert inbox.pending_on([KEYS.cmd]) == 0 and inbox.pending_on([KEYS.meas]) == 1
