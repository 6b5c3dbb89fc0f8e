"""The identifier's live view, received by Foxglove's own client.

The client is ``@foxglove/ws-protocol`` (Foxglove's WebSocket protocol library, run by
node from ``tests/foxglove_client/listen.js``), not code of this project: what it counts is
what Foxglove would show. It is installed with npm into ``~/.cache/auv-excite/node`` on
first use; the tests skip where node, npm or the npm registry is missing.
"""

import base64
import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from auv_excite.middleware import contract as c
from auv_excite.middleware.live import LiveView, LiveViewError, parse_address
from auv_excite.middleware.recording import EVENTS_TOPIC, POSE_TOPIC, McapRecorder, read_log
from auv_excite.middleware.trial import TrialSpec, launch_trial
from auv_excite.middleware.zenoh_config import free_tcp_ports
from auv_excite.models import build_model
from auv_excite.models.nuisances import Nuisances
from auv_excite.signals import time_grid
from auv_excite.signals.profiles import profile_from_input, save_profile
from auv_excite.signals.standard import standard_input

LISTEN = Path(__file__).parent / "foxglove_client" / "listen.js"
NODE_DIR = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "auv-excite" / "node"
PACKAGES = ("@foxglove/ws-protocol@0.8", "ws@8")


@pytest.fixture(scope="module")
def node_client():
    """The environment that lets node find Foxglove's client library."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if not (node and npm):
        pytest.skip("node and npm are needed to run Foxglove's own WebSocket client")
    modules = NODE_DIR / "node_modules"
    if not (modules / "@foxglove" / "ws-protocol").is_dir() or not (modules / "ws").is_dir():
        NODE_DIR.mkdir(parents=True, exist_ok=True)
        run = subprocess.run(
            [npm, "install", "--silent", "--no-audit", "--no-fund", "--prefix", str(NODE_DIR),
             *PACKAGES], capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        if run.returncode != 0:
            pytest.skip(f"npm could not install {PACKAGES}: {run.stderr[-300:]}")
    return {**os.environ, "NODE_PATH": str(modules)}


class Listener:
    """``node listen.js URL SECONDS`` in the background."""

    def __init__(self, env, url: str, seconds: float):
        self.proc = subprocess.Popen(
            ["node", str(LISTEN), url, str(seconds)], env=env, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True,
        )  # fmt: skip

    def subscribed(self, timeout: float = 30.0) -> list[str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if line.startswith('{"subscribed"'):
                return json.loads(line)["subscribed"]
            if not line and self.proc.poll() is not None:
                break
        raise AssertionError(f"the client never subscribed: {self.proc.stderr.read()}")

    def result(self, timeout: float = 120.0) -> dict:
        out, err = self.proc.communicate(timeout=timeout)
        lines = [ln for ln in out.splitlines() if ln.startswith('{"counts"')]
        assert lines, (out, err)
        return json.loads(lines[-1])


def test_addresses_are_checked_and_default_to_loopback():
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("192.168.1.2:9000") == ("192.168.1.2", 9000)
    for bad in ("", "host:", "70000", "a:b"):
        with pytest.raises(LiveViewError, match=r"expected \[HOST:\]PORT"):
            parse_address(bad)


def test_the_live_view_sends_what_the_recorder_writes(node_client, tmp_path):
    keys = c.Keys("hydrolab300")
    live = LiveView("127.0.0.1:0")
    try:
        assert live.host == "127.0.0.1" and live.port > 0
        listener = Listener(node_client, f"ws://127.0.0.1:{live.port}", 6)
        with McapRecorder(tmp_path / "live.mcap", keys, mirror=live) as rec:
            # one message per channel advertises it; the client subscribes to each
            first = c.Measurement(0, 1, "t", 0, 0.0, 0.05, {"v": 0.0}, {"delta_r": 0.0})
            rec.write(keys.meas, c.encode(first), log_time_ns=1, publish_time_ns=1, seq=0)
            rec.write_pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], log_time_ns=1, stamp_ns=1)
            rec.write_event("trial t start", name="player", log_time_ns=1)
            topics = set(listener.subscribed())
            while not {keys.meas, POSE_TOPIC, EVENTS_TOPIC} <= topics:
                topics |= set(listener.subscribed())
            time.sleep(0.5)
            for k in range(1, 201):
                m = c.Measurement(k, 1 + k, "t", k, 0.05 * k, 0.05, {"v": 1e-3 * k},
                                  {"delta_r": 0.0})  # fmt: skip
                rec.write(keys.meas, c.encode(m), log_time_ns=10 + k, publish_time_ns=1 + k,
                          seq=k)  # fmt: skip
                rec.write_pose([0.0, 0.1 * k, 2.0], [0.0, 0.0, 0.0, 1.0], log_time_ns=10 + k,
                               stamp_ns=10 + k)  # fmt: skip
                time.sleep(0.002)
        got = listener.result()
    finally:
        live.close()
    assert got["counts"][keys.meas] >= 200 and got["counts"][POSE_TOPIC] >= 200
    assert got["schemas"][keys.meas] == c.schema_of("meas")["title"]
    assert got["schemas"][POSE_TOPIC] == "foxglove.PoseInFrame"
    last = c.decode("meas", base64.b64decode(got["last_payload"][keys.meas]))
    assert last.k == 200 and last.y == {"v": 0.2}  # the payload itself, unchanged


def test_the_recorder_s_channels_are_advertised_whole_before_any_message(node_client):
    # Channels made while a client connects may be advertised to it and then refused
    # when it subscribes (foxglove-sdk 0.30: "attempted to subscribe to unknown channel");
    # the identifier's live view declares every channel its recorder mirrors first.
    from auv_excite.middleware.recording import TF_TOPIC, mirror_channels

    keys = c.Keys("hydrolab300")
    specs = mirror_channels(keys)
    live = LiveView("127.0.0.1:0", channels=specs)
    try:
        listener = Listener(node_client, f"ws://127.0.0.1:{live.port}", 60)
        topics = set(listener.subscribed())
        assert topics == {spec[0] for spec in specs}
        assert {keys.key(k) for k in c.KINDS} | {TF_TOPIC, POSE_TOPIC, EVENTS_TOPIC} == topics
        deadline = time.monotonic() + 30
        while not live.has_subscribers(keys.meas) and time.monotonic() < deadline:
            time.sleep(0.05)  # its subscriptions reach the server
        meas = next(spec for spec in specs if spec[0] == keys.meas)
        for k in range(20):
            m = c.Measurement(k, 1 + k, "t", k, 0.05 * k, 0.05, {"v": 0.0}, {"delta_r": 0.0})
            live.message(*meas, c.encode(m), 1 + k)
        time.sleep(0.5)
        listener.proc.terminate()  # it prints what it received
        got = listener.result()
    finally:
        live.close()
    assert (
        got["counts"][keys.meas] == 20 and got["schemas"][keys.meas] == c.schema_of("meas")["title"]
    )


def test_a_port_in_use_is_refused_with_the_address():
    first = LiveView("127.0.0.1:0")
    try:
        with pytest.raises(LiveViewError, match=f"127.0.0.1:{first.port}"):
            LiveView(f"127.0.0.1:{first.port}")
    finally:
        first.close()


@pytest.mark.realtime
def test_a_trial_at_sea_streams_live_and_identifies_with_its_nuisances(node_client, tmp_path):
    # A sway trial that starts at v = 0.15 m/s with DVL and IMU offsets, identified with
    # those nuisances estimated, watched live: the client receives >= 95 % of what the
    # identifier logged from its subscription on, and the derivatives are within 3 CRLB
    # std of the truth.
    m = build_model("sway")
    t = time_grid(30.0, 0.05)
    u = standard_input("aprbs", m, t, amplitude=np.deg2rad(10), rng=2)
    profile = save_profile(profile_from_input(m, u, 0.05, name="sea"), tmp_path / "sea.json")
    (port,) = free_tcp_ports(1)
    listener = Listener(node_client, f"ws://127.0.0.1:{port}", 60)
    spec = TrialSpec(
        profile=profile, out_dir=tmp_path / "logs", trial_id="sea", rate_factor=4.0,
        foxglove=f"127.0.0.1:{port}", sensor_bias={"v": -0.002, "vdot": 0.004},
        initial_state={"v": 0.15},
        nuisances=Nuisances(bias={"v": "estimate", "vdot": "estimate"},
                            initial={"v": "estimate"}),
    )  # fmt: skip
    outcome = launch_trial(spec)
    listener.proc.terminate()  # it prints what it received
    got = listener.result()
    assert outcome.exit_code == 0, outcome
    ident = outcome.summaries["identify"]
    assert ident["foxglove"] == f"ws://127.0.0.1:{port}" and ident["foxglove_sent"] > 0
    final = {p["name"]: p for p in ident["final"]["parameters"]}
    for name, truth in zip(m.parameter_names, m.theta_nominal, strict=True):
        assert abs(final[name]["estimate"] - truth) < 3 * final[name]["crlb_std"], name
    # the final estimate carries the nuisances, each within 3 CRLB std of the sea's values
    nuisances = {p["name"]: p for p in ident["final"]["nuisances"]}
    for name, truth in (("x0_v", 0.15), ("bias_v", -0.002), ("bias_vdot", 0.004)):
        assert abs(nuisances[name]["estimate"] - truth) < 3 * nuisances[name]["crlb_std"], name
    log = read_log(outcome.mcap)
    assert json.loads(log.metadata["identification"]["initial"]) == {"v": "estimate"}
    keys = c.Keys("hydrolab300")
    for topic in (keys.meas, keys.cmd, keys.truth):
        assert topic in got["first"], (topic, got["counts"], ident.get("foxglove_sent"))
        since = int(got["first"][topic])
        logged = sum(1 for msg in log.messages if msg.topic == topic and msg.log_time_ns >= since)
        assert logged > 100 and got["counts"][topic] >= 0.95 * logged, (topic, got, logged)
