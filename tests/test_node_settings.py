"""Node and trial settings that would fail late, silently, or outside --out are refused
up front, with what is allowed (the middleware audit's findings)."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from auv_excite.core.errors import AuvExciteError
from auv_excite.middleware.nodes.identifier import IdentifierConfig, run_identifier
from auv_excite.middleware.nodes.player import PlayerConfig, PlayPlan, default_envelope
from auv_excite.middleware.nodes.sim import SimConfig
from auv_excite.middleware.zenoh_config import ZenohSettings, free_tcp_ports


def _plan() -> PlayPlan:
    from auv_excite.models import build_model

    m = build_model("sway")
    u = np.zeros((40, 1))
    return PlayPlan("p", "0" * 64, "sway", "hydrolab300", m.input_names, m.parameter_names,
                    0.05, u, m.input_lower, m.input_upper, {})  # fmt: skip


@pytest.mark.parametrize(
    "role, endpoint",
    [
        ("connect", "tcp/127.0.0.1:notaport"),
        ("connect", "tcp/127.0.0.1:99999"),
        ("connect", "tcp/127.0.0.1:0"),  # 0 ("any port") only to listen on
        ("connect", "udp/"),
        ("listen", "tcp/:7447"),
        ("listen", "unixsock-stream/"),
    ],
)
def test_malformed_endpoints_are_refused(role, endpoint):
    with pytest.raises(AuvExciteError, match="Zenoh .* endpoint"):
        ZenohSettings(**{role: (endpoint,)})


@pytest.mark.parametrize(
    "endpoint",
    ["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tls/host.lan:7447#iface=eth0", "udp/10.0.0.2:7447"],
)
def test_wellformed_endpoints_pass(endpoint):
    ZenohSettings(connect=(endpoint,), listen=(endpoint,))
    ZenohSettings(listen=("tcp/127.0.0.1:0",))


@pytest.mark.parametrize("trial_id", ["../escaped", "a/b", ".hidden", "", "x" * 129, "sp ace"])
def test_trial_ids_that_are_not_a_file_stem_are_refused(trial_id, tmp_path):
    from auv_excite.middleware.trial import TrialSpec

    with pytest.raises(AuvExciteError, match="letters, digits"):
        IdentifierConfig(trial_id=trial_id, out_dir=tmp_path)
    with pytest.raises(AuvExciteError, match="letters, digits"):
        PlayerConfig(_plan(), trial_id)
    with pytest.raises(AuvExciteError, match="letters, digits"):
        TrialSpec(profile="p.json", trial_id=trial_id)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(factor=0.0), "envelope factor"),
        (dict(factor=math.nan), "envelope factor"),
        (dict(factor=-1.0), "envelope factor"),
        (dict(snr=0.0), "envelope snr"),
        (dict(snr=-1.0), "envelope snr"),
    ],
)
def test_default_envelope_refuses_settings_that_would_drop_limits(kwargs, message):
    # an envelope of {} (or without v) would play the trial with no abort protection
    with pytest.raises(AuvExciteError, match=message):
        default_envelope(_plan(), **kwargs)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(silence_timeout=math.inf), "silence_timeout must be a finite time"),
        (dict(wait_timeout=math.inf), "wait_timeout must be a finite time"),
        (dict(lead=math.inf), "lead must be a finite time"),
        (dict(lead=-0.1), "lead must be a finite time"),
    ],
)
def test_player_timing_settings_must_be_finite(kwargs, message):
    with pytest.raises(AuvExciteError, match=message):
        PlayerConfig(_plan(), "t", **kwargs)


@pytest.mark.parametrize(
    "kwargs, message",
    [(dict(seed=-1), "seed must be an integer >= 0"), (dict(max_ticks=0), "max_ticks")],
)
def test_sim_settings_are_refused_before_the_node_starts(kwargs, message):
    with pytest.raises(AuvExciteError, match=message):
        SimConfig(**kwargs)


def test_cli_refusals_say_what_the_user_typed(capsys, tmp_path):
    from auv_excite.cli.main import main

    assert main(["node", "sim", "--rate-limit-deg", "-1"]) == 2
    assert "--rate-limit-deg must be > 0 [deg/s], got -1.0" in capsys.readouterr().err
    prof = "auv_excite/signals/designs/sway-robust.json"
    assert main(["node", "player", "--profile", prof, "--envelope", "v=0.1", "--envelope",
                 "none"]) == 2  # fmt: skip
    assert "cannot be given with limits" in capsys.readouterr().err
    # the launcher parses --envelope as the player does: refused before any node starts
    assert main(["trial", "--profile", prof, "--envelope", "v=0.1", "--envelope", "none",
                 "--out", str(tmp_path / "logs")]) == 2  # fmt: skip
    assert "cannot be given with limits" in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()
    assert main(["trial", "--profile", "auv_excite/signals/designs/6dof-robust.json",
                 "--model", "sway"]) == 2  # fmt: skip
    assert "is a '6dof' profile" in capsys.readouterr().err


def test_identifier_with_a_bad_viewer_url_leaves_no_log(tmp_path):
    (port,) = free_tcp_ports(1)
    cfg = IdentifierConfig(trial_id="R1", out_dir=tmp_path, rerun_connect="notaurl",
                           zenoh=ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)))  # fmt: skip
    with pytest.raises(AuvExciteError, match="rerun viewer URL 'notaurl' is not valid"):
        run_identifier(cfg, threading.Event())
    assert list(tmp_path.iterdir()) == []


def test_identifier_whose_listen_port_is_taken_leaves_no_log(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        cfg = IdentifierConfig(trial_id="T2", out_dir=tmp_path,
                               zenoh=ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)))  # fmt: skip
        with pytest.raises(AuvExciteError):
            run_identifier(cfg, threading.Event())
    assert list(tmp_path.iterdir()) == []


def test_replay_publish_needs_somewhere_to_publish(tmp_path, capsys):
    from auv_excite.cli.main import main

    log = tmp_path / "x.mcap"
    log.write_bytes(b"")  # never read: the options are refused first
    assert main(["replay", str(log), "--publish"]) == 2
    assert "--publish needs somewhere to publish" in capsys.readouterr().err
    bad = tmp_path / "bad.json5"
    bad.write_text("{ this is not json5")
    assert main(["replay", str(log), "--publish", "--zenoh-config", str(bad)]) == 2
    assert "could not be loaded" in capsys.readouterr().err


def test_a_trial_whose_identifier_dies_at_once_ends_without_waiting_and_without_a_log(
    tmp_path, capsys
):
    # The identifier refuses its settings (exit 2) before the trial; the player used to wait
    # its whole wait_timeout (60 s) for it and end "nodes not alive". Now the launcher stops
    # the player (a clean stop before the trial) once the grace period has passed.
    import json

    from auv_excite.cli.main import main
    from auv_excite.middleware.nodes.common import SUMMARY_PREFIX

    code = main(["trial", "--rate-factor", "4", "--rerun-connect", "notaurl", "--out",
                 str(tmp_path), "--trial-id", "RC"])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 2 and "node identify exited with 2" in out and "none written" in out
    assert not (tmp_path / "RC.mcap").exists()
    line = next(
        ln
        for ln in (tmp_path / "RC.player.out").read_text().splitlines()
        if ln.startswith(SUMMARY_PREFIX)
    )
    player = json.loads(line[len(SUMMARY_PREFIX) :])
    assert player["reason"] == "stopped by signal before the trial started"
