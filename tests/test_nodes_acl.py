"""The access control list of docs/MIDDLEWARE.md ("TLS and access control") with
user/password subjects instead of certificates: the doc's rules and policies as written,
each subject's ``cert_common_names`` turned into ``usernames``, on a router without TLS
(``transport/auth/usrpwd``). Each user gets its role's keys (a spot check; the full table is
checked with certificates in tests/test_nodes_tls.py), and an unknown user gets no session."""

import queue
import time

import pytest
from test_nodes_tls import SETTLE, doc_acl, drain, wait_until

from auv_excite.middleware import contract as c
from auv_excite.middleware.zenoh_config import (
    ZenohConfigError,
    ZenohSettings,
    free_tcp_ports,
    open_session,
)

KEYS = c.Keys("hydrolab300")


def acl_with_usernames() -> dict:
    acl = doc_acl()
    for subject in acl["subjects"]:
        subject["usernames"] = subject.pop("cert_common_names")
    return acl


def test_the_doc_acl_with_usernames_gives_each_role_its_own_keys(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text(
        "player:pw-player\nvehicle:pw-veh\nidentifier:pw-id\nguest:pw-guest\nrouter:pw-router\n"
    )
    (port,) = free_tcp_ports(1)
    ep = f"tcp/127.0.0.1:{port}"

    def auth(user, pw, dictionary=False):
        d = {"user": user, "password": pw}
        if dictionary:
            d["dictionary_file"] = str(users)
        return {"transport/auth/usrpwd": d}

    def client(user, pw):
        return ZenohSettings(connect=(ep,), mode="client", extra=auth(user, pw))

    router = ZenohSettings(
        listen=(ep,),
        mode="router",
        extra={**auth("router", "pw-router", True), "access_control": acl_with_usernames()},
    )
    got = {who: queue.Queue() for who in ("vehicle", "player", "guest")}

    def record(who):
        return lambda s: got[who].put((str(s.key_expr).rpartition("/")[2], s.payload.to_bytes()))

    with (
        open_session(router),
        open_session(client("vehicle", "pw-veh")) as vehicle,
        open_session(client("player", "pw-player")) as player,
        open_session(client("guest", "pw-guest")) as guest,
        open_session(client("guest", "pw-guest")) as watcher,  # a second guest, listening
    ):
        vehicle.declare_subscriber(KEYS.cmd, record("vehicle"))
        player.declare_subscriber(KEYS.meas, record("player"))
        watcher.declare_subscriber(KEYS.all, record("guest"))
        # ready: the router knows every subscription (probes of allowed puts get through)
        seen = {who: [] for who in got}

        def probed() -> bool:
            player.put(KEYS.cmd, b"probe")
            vehicle.put(KEYS.meas, b"probe")
            for who, q in got.items():
                seen[who] += drain(q, 100, timeout=0.0)
            return all(seen.values()) and len({k for k, _ in seen["guest"]}) == 2

        assert wait_until(probed)
        for _ in range(3):
            player.put(KEYS.cmd, b"from-player")
            guest.put(KEYS.cmd, b"from-guest")
            guest.put(KEYS.meas, b"guest-meas")
            vehicle.put(KEYS.meas, b"vehicle-meas")
            vehicle.put(KEYS.estimate, b"vehicle-estimate")  # not the vehicle's key
        expected = {"vehicle": 3, "player": 3, "guest": 6}
        arrived = {who: [] for who in got}

        def all_in() -> bool:
            for who, q in got.items():
                arrived[who] += [m for m in drain(q, 100, timeout=0.0) if m[1] != b"probe"]
            return all(len(arrived[who]) >= n for who, n in expected.items())

        wait_until(all_in)
        time.sleep(SETTLE)
        all_in()
        with pytest.raises(ZenohConfigError, match="Unable to connect"):
            open_session(client("mallory", "nope"))
        with pytest.raises(ZenohConfigError, match="Unable to connect"):
            open_session(client("player", "wrong"))
    arrived = {who: sorted(msgs) for who, msgs in arrived.items()}
    assert arrived["vehicle"] == [("cmd", b"from-player")] * 3  # the player's commands only
    assert arrived["player"] == [("meas", b"vehicle-meas")] * 3  # the vehicle's data only
    assert arrived["guest"] == sorted([("cmd", b"from-player"), ("meas", b"vehicle-meas")] * 3)
