"""A ``--zenoh-config`` file keeps the loopback-only defaults for every key it does not set
(Zenoh's own defaults listen on every interface and scout by multicast and gossip), and a
session whose effective configuration reaches beyond this machine says so in one warning."""

import contextlib
import json
import logging
import os
import signal
import subprocess
import sys

import pytest
import zenoh

from auv_excite.middleware.zenoh_config import (
    SAFE_DEFAULTS,
    ZenohSettings,
    build_config,
    exposure,
    free_tcp_ports,
    open_session,
)

WARNING = "Zenoh session reaches beyond this machine"


def get(conf, key):
    return json.loads(conf.get_json(key))


def config_file(tmp_path, text: str) -> ZenohSettings:
    path = tmp_path / "zenoh.json5"
    path.write_text(text)
    return ZenohSettings(config_file=str(path))


def warnings(caplog) -> list[str]:
    return [
        r.getMessage()
        for r in caplog.records
        if r.name == "auv_excite.middleware.zenoh_config" and r.levelno == logging.WARNING
    ]


def test_a_file_that_sets_only_the_mode_keeps_loopback_and_no_scouting(tmp_path, caplog):
    settings = config_file(tmp_path, '{mode: "peer"}')
    raw = zenoh.Config.from_file(settings.config_file)  # what zenoh alone makes of the file
    assert get(raw, "listen/endpoints")["peer"] == ["tcp/[::]:0"]
    assert get(raw, "scouting/multicast/enabled") is None  # Zenoh's default: on
    conf = build_config(settings)
    assert get(conf, "listen/endpoints") == SAFE_DEFAULTS["listen/endpoints"]
    assert get(conf, "listen/endpoints")["peer"] == ["tcp/127.0.0.1:0"]
    assert get(conf, "scouting/multicast/enabled") is False
    assert get(conf, "scouting/gossip/enabled") is False
    assert exposure(conf) == []
    with caplog.at_level(logging.WARNING), open_session(settings):
        pass
    assert warnings(caplog) == []


def test_the_default_settings_open_without_a_warning(caplog):
    (port,) = free_tcp_ports(1)  # what a node given no Zenoh flags listens on
    with caplog.at_level(logging.WARNING):
        with open_session(ZenohSettings()):
            pass
        with open_session(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",))):
            pass
    assert warnings(caplog) == []


def test_a_file_listening_on_every_interface_is_kept_and_warned_about(tmp_path, caplog):
    (port,) = free_tcp_ports(1)
    settings = config_file(
        tmp_path, f'{{mode: "peer", listen: {{endpoints: ["tcp/0.0.0.0:{port}"]}}}}'
    )
    conf = build_config(settings)
    assert get(conf, "listen/endpoints") == [f"tcp/0.0.0.0:{port}"]
    assert get(conf, "scouting/multicast/enabled") is False  # not set by the file
    with caplog.at_level(logging.WARNING), open_session(settings):
        pass
    assert warnings(caplog) == [
        f"{WARNING}: listens on tcp/0.0.0.0:{port} (config file: {settings.config_file})"
    ]


def test_a_file_enabling_multicast_scouting_is_kept_and_warned_about(tmp_path, caplog, monkeypatch):
    settings = config_file(
        tmp_path,
        '{mode: "peer", listen: {endpoints: ["tcp/127.0.0.1:0"]},'
        " scouting: {multicast: {enabled: true}, gossip: {enabled: true}}}",
    )
    conf = build_config(settings)
    assert get(conf, "scouting/multicast/enabled") is True
    assert get(conf, "scouting/gossip/enabled") is True
    assert exposure(conf) == ["multicast scouting is on", "gossip scouting is on"]
    opened = []  # no real session: it would scout the machine's network
    monkeypatch.setattr(zenoh, "open", lambda c: opened.append(c) or contextlib.nullcontext())
    with caplog.at_level(logging.WARNING), open_session(settings):
        pass
    assert len(opened) == 1
    assert warnings(caplog) == [
        f"{WARNING}: multicast scouting is on; gossip scouting is on "
        f"(config file: {settings.config_file})"
    ]


@pytest.mark.parametrize(
    "endpoint, wide",
    [
        ("tcp/127.0.0.1:7447", False),
        ("tcp/127.3.2.1:7447", False),
        ("tls/[::1]:7447", False),
        ("tcp/localhost:7447", False),
        ("unixsock-stream//tmp/zenoh.sock", False),
        ("tcp/0.0.0.0:7447", True),
        ("tcp/[::]:7447", True),
        ("tls/10.0.0.2:7447#iface=eth0", True),
        ("udp/vehicle.lab:7447", True),
    ],
)
def test_which_listen_endpoints_count_as_beyond_loopback(endpoint, wide):
    conf = build_config(ZenohSettings(listen=(endpoint,)))
    assert exposure(conf) == ([f"listens on {endpoint}"] if wide else [])


def test_flags_and_the_mode_apply_over_the_file(tmp_path):
    settings = config_file(tmp_path, '{mode: "peer", listen: {endpoints: ["tcp/0.0.0.0:0"]}}')
    flagged = ZenohSettings(
        config_file=settings.config_file, mode="router", listen=("tcp/127.0.0.1:0",)
    )
    conf = build_config(flagged)
    assert get(conf, "mode") == "router"
    assert get(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    # a router whose file sets no listen endpoints listens on loopback, Zenoh's port
    router = build_config(ZenohSettings(config_file=config_file(tmp_path, "{}").config_file,
                                        mode="router"))  # fmt: skip
    assert exposure(router) == []
    assert get(router, "listen/endpoints")["router"] == ["tcp/127.0.0.1:7447"]


def test_a_node_says_the_warning_on_stderr(tmp_path):
    path = tmp_path / "wide.json5"
    path.write_text('{mode: "peer", listen: {endpoints: ["tcp/0.0.0.0:0"]}}')
    run = subprocess.run(
        [sys.executable, "-m", "auv_excite.cli.main", "node", "sim", "--max-ticks", "1",
         "--zenoh-config", str(path)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    lines = [ln for ln in run.stderr.splitlines() if WARNING in ln]
    assert len(lines) == 1
    assert lines[0].endswith(f"{WARNING}: listens on tcp/0.0.0.0:0 (config file: {path})")


def test_the_router_entry_runs_until_a_signal_and_refuses_a_bad_file(tmp_path):
    (port,) = free_tcp_ports(1)
    good = tmp_path / "router.json5"
    good.write_text(f'{{listen: {{endpoints: ["tcp/127.0.0.1:{port}"]}}}}')
    bad = tmp_path / "bad.json5"
    bad.write_text("{ this is not json5")
    cmd = [sys.executable, "-m", "auv_excite", "router"]
    run = subprocess.run([*cmd, str(bad)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "could not be loaded" in run.stderr
    env = {k: v for k, v in os.environ.items() if k != "RUST_LOG"}
    proc = subprocess.Popen([*cmd, str(good)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)  # fmt: skip
    try:
        line = proc.stdout.readline()
        with open_session(ZenohSettings(mode="client", connect=(f"tcp/127.0.0.1:{port}",))) as s:
            routers = list(s.info.routers_zid())
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
        proc.wait()
    assert line.startswith("zenoh router ") and f"['tcp/127.0.0.1:{port}']" in line
    assert len(routers) == 1
    assert proc.returncode == 0, err
    assert WARNING not in err


class _ClosesBadly:
    """Stands for a session whose close runs into Zenoh's close timeout."""

    closed = 0

    def close(self):
        type(self).closed += 1
        raise zenoh.ZError("Closing session (timeout 10s): close operation timed out")


def test_a_session_that_cannot_close_is_warned_about_and_the_work_stands(monkeypatch, caplog):
    from auv_excite.middleware import zenoh_config

    monkeypatch.setattr(zenoh_config, "open_session", lambda settings: _ClosesBadly())
    with zenoh_config.session_scope(ZenohSettings()) as session:
        assert isinstance(session, _ClosesBadly)
    assert _ClosesBadly.closed == 1
    assert any("did not close cleanly" in w and "timed out" in w for w in warnings(caplog))
    # an error of the work itself still reaches the caller, and the session is closed
    with pytest.raises(RuntimeError, match="the work failed"):
        with zenoh_config.session_scope(ZenohSettings()):
            raise RuntimeError("the work failed")
    assert _ClosesBadly.closed == 2


def test_a_real_session_closes_quietly_in_its_scope(caplog):
    from auv_excite.middleware.zenoh_config import session_scope

    (port,) = free_tcp_ports(1)
    with session_scope(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",))) as session:
        session.put("auv/test/scope", b"x")
    assert session.is_closed()
    assert not any("did not close cleanly" in w for w in warnings(caplog)), warnings(caplog)
