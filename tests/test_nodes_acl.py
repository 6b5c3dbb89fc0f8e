"""Access control on the command key: with user/password authentication and Zenoh's ACL,
only the player's credentials may publish on ``cmd``; another authenticated peer is
refused there (and still allowed elsewhere), and an unknown user cannot connect at all.
The same rules apply with TLS certificates (``cert_common_names``), see docs/MIDDLEWARE.md."""

import queue
import time

from auv_excite import contract as c
from auv_excite.zenoh_config import ZenohSettings, free_tcp_ports, open_session

KEYS = c.Keys("hydrolab300")


def acl_rules() -> dict:
    data = [KEYS.meas, KEYS.truth, KEYS.trial, KEYS.estimate, KEYS.errors, KEYS.nodes]
    everything = [
        "put", "delete", "declare_subscriber", "declare_queryable", "query", "reply",
        "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
    ]  # fmt: skip
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {
                "id": "data",
                "messages": everything,
                "flows": ["ingress", "egress"],
                "permission": "allow",
                "key_exprs": data,
            },
            {
                "id": "cmd_from_player",
                "messages": ["put"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [KEYS.cmd],
            },
            {
                "id": "cmd_to_vehicle",
                "messages": ["put", "declare_subscriber"],
                "flows": ["egress"],
                "permission": "allow",
                "key_exprs": [KEYS.cmd],
            },
        ],  # fmt: skip
        "subjects": [
            {"id": "crew", "usernames": ["player", "identifier", "guest"]},
            {"id": "player", "usernames": ["player"]},
        ],
        "policies": [
            {"rules": ["data", "cmd_to_vehicle"], "subjects": ["crew"]},
            {"rules": ["cmd_from_player"], "subjects": ["player"]},
        ],
    }


def test_only_the_players_credentials_may_publish_commands(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("player:pw-player\nidentifier:pw-id\nguest:pw-guest\nvehicle:pw-veh\n")
    (port,) = free_tcp_ports(1)
    ep = f"tcp/127.0.0.1:{port}"

    def auth(user, pw, dictionary=False):
        d = {"user": user, "password": pw}
        if dictionary:
            d["dictionary_file"] = str(users)
        return {"transport/auth/usrpwd": d}

    vehicle = ZenohSettings(
        listen=(ep,), extra={**auth("vehicle", "pw-veh", True), "access_control": acl_rules()}
    )
    got = {KEYS.cmd: queue.Queue(), KEYS.meas: queue.Queue()}
    with open_session(vehicle) as veh:
        for key, q in got.items():
            veh.declare_subscriber(key, lambda s, q=q: q.put(s.payload.to_bytes()))
        with (
            open_session(ZenohSettings(connect=(ep,), extra=auth("player", "pw-player"))) as player,
            open_session(ZenohSettings(connect=(ep,), extra=auth("guest", "pw-guest"))) as guest,
            open_session(ZenohSettings(connect=(ep,), extra=auth("mallory", "nope"))) as mallory,
        ):
            deadline = time.monotonic() + 10
            while len(veh.info.peers_zid()) < 2 and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.3)
            for _ in range(5):
                player.put(KEYS.cmd, b"from-player")
                guest.put(KEYS.cmd, b"from-guest")
                mallory.put(KEYS.cmd, b"from-mallory")
                guest.put(KEYS.meas, b"guest-meas")
                time.sleep(0.05)
            time.sleep(0.5)
            n_peers = len(veh.info.peers_zid())
    cmds = [got[KEYS.cmd].get() for _ in range(got[KEYS.cmd].qsize())]
    meas = [got[KEYS.meas].get() for _ in range(got[KEYS.meas].qsize())]
    assert cmds == [b"from-player"] * 5  # the guest's and mallory's commands never arrive
    assert meas == [b"guest-meas"] * 5  # the guest is allowed on the data keys
    assert n_peers == 2  # mallory (unknown user) never got a session with the vehicle
