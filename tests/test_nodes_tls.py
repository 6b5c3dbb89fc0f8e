"""TLS with client certificates (mTLS) and access control on the command key, run from the
two JSON5 files of docs/MIDDLEWARE.md ("TLS and access control on cmd") as written, only
the address and the certificate files changed: the player's certificate may put on ``cmd``,
the guest's may not (and still may on ``meas``), and a peer without a certificate, or with
one from another CA, gets no session with the vehicle."""

import queue
import re
import secrets
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from auv_excite import contract as c
from auv_excite.zenoh_config import ZenohSettings, free_tcp_ports, open_session

KEYS = c.Keys("hydrolab300")
DOC = Path(__file__).resolve().parent.parent / "docs" / "MIDDLEWARE.md"
OPENSSL = shutil.which("openssl") or shutil.which("/usr/bin/openssl")
DOC_ADDRESS = "tls/10.0.0.2:7447"


def doc_configs() -> tuple[str, str]:
    """The vehicle's and the player's JSON5 files from the TLS section of the doc."""
    text = DOC.read_text()
    section = text[text.index("### TLS and access control on `cmd`") :]
    section = section[: section.index("\n## ")]
    blocks = re.findall(r"```json5\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 2, "the TLS section should show the vehicle's and the player's file"
    vehicle, player = blocks
    assert "enable_mtls: true" in vehicle and "cert_common_names" in vehicle
    assert "connect_certificate" in player and DOC_ADDRESS in player
    return vehicle, player


def openssl(*args, cwd: Path) -> None:
    subprocess.run([OPENSSL, *args], cwd=cwd, check=True, capture_output=True, timeout=30)


def make_ca(d: Path, name: str) -> None:
    """A self-signed CA ``<name>.pem`` / ``<name>-key.pem`` in ``d``."""
    (d / f"{name}.cnf").write_text(
        "[req]\ndistinguished_name = dn\nx509_extensions = ca\nprompt = no\n[dn]\n"
        f"CN = {name}\n[ca]\nbasicConstraints = critical, CA:TRUE\n"
        "keyUsage = critical, keyCertSign, cRLSign\nsubjectKeyIdentifier = hash\n"
    )
    openssl(
        "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", f"{name}-key.pem", "-out", f"{name}.pem", "-days", "2",
        "-config", f"{name}.cnf", cwd=d,
    )  # fmt: skip


def make_cert(d: Path, ca: str, cn: str, out: str, san: str | None = None) -> None:
    """A certificate ``<out>.pem`` / ``<out>-key.pem`` for common name ``cn`` signed by
    ``ca``; ``san`` e.g. ``IP:127.0.0.1,DNS:localhost`` for a server."""
    ext = (
        "basicConstraints = critical, CA:FALSE\nkeyUsage = critical, digitalSignature\n"
        "extendedKeyUsage = serverAuth, clientAuth\n"
    )
    if san:
        ext += f"subjectAltName = {san}\n"
    (d / f"{out}.ext").write_text(ext)
    openssl(
        "req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", f"{out}-key.pem", "-out", f"{out}.csr", "-subj", f"/CN={cn}", cwd=d,
    )  # fmt: skip
    openssl(
        "x509", "-req", "-in", f"{out}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}-key.pem",
        "-set_serial", str(secrets.randbits(63)), "-days", "2", "-out", f"{out}.pem",
        "-extfile", f"{out}.ext", cwd=d,
    )  # fmt: skip


def settings_from(text: str, path: Path) -> ZenohSettings:
    path.write_text(text)
    return ZenohSettings(config_file=str(path))


def drain(q: queue.Queue, n: int, timeout: float) -> list:
    """Up to ``n`` items from ``q``, waiting at most ``timeout`` seconds in all."""
    out, deadline = [], time.monotonic() + timeout
    while len(out) < n:
        try:
            out.append(q.get(timeout=max(0.0, deadline - time.monotonic())))
        except queue.Empty:
            break
    return out


@pytest.mark.skipif(OPENSSL is None, reason="no openssl executable to make test certificates")
def test_only_the_players_certificate_may_publish_commands(tmp_path):
    make_ca(tmp_path, "lab-ca")
    make_cert(tmp_path, "lab-ca", "vehicle", "vehicle", san="IP:127.0.0.1,DNS:localhost")
    make_cert(tmp_path, "lab-ca", "player", "player")
    make_cert(tmp_path, "lab-ca", "guest", "guest")
    make_ca(tmp_path, "other-ca")  # a certificate that claims to be the player, wrong CA
    make_cert(tmp_path, "other-ca", "player", "impostor")

    vehicle_doc, player_doc = doc_configs()
    (port,) = free_tcp_ports(1)
    ep = f"tls/127.0.0.1:{port}"

    def files(text: str, **names) -> str:
        for doc_name, real in names.items():
            text = text.replace(f'"{doc_name.replace("_", "-")}.pem"', f'"{tmp_path / real}"')
        return text.replace(DOC_ADDRESS, ep)

    vehicle = settings_from(
        files(vehicle_doc, vehicle="vehicle.pem", vehicle_key="vehicle-key.pem",
              lab_ca="lab-ca.pem"),
        tmp_path / "vehicle.json5",
    )  # fmt: skip

    def client(who: str, ca: str = "lab-ca.pem") -> ZenohSettings:
        return settings_from(
            files(player_doc, player=f"{who}.pem", player_key=f"{who}-key.pem", lab_ca=ca),
            tmp_path / f"{who}.json5",
        )

    # A TLS client that checks the vehicle but presents no certificate of its own.
    no_cert_doc = re.sub(r"\n\s*(connect_certificate|enable_mtls):[^\n]*", "", player_doc)
    assert "connect_private_key" not in no_cert_doc and "enable_mtls" not in no_cert_doc
    no_cert = settings_from(files(no_cert_doc, lab_ca="lab-ca.pem"), tmp_path / "nocert.json5")

    got = {KEYS.cmd: queue.Queue(), KEYS.meas: queue.Queue()}
    t_start = time.monotonic()
    with open_session(vehicle) as veh:
        for key, q in got.items():
            veh.declare_subscriber(key, lambda s, q=q: q.put(s.payload.to_bytes()))
        with (
            open_session(client("player")) as player,
            open_session(client("guest")) as guest,
            open_session(client("impostor")) as impostor,
            open_session(no_cert) as anonymous,
        ):
            deadline = time.monotonic() + 10
            while len(veh.info.peers_zid()) < 2 and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.3)  # let the subscriptions propagate
            for _ in range(5):
                player.put(KEYS.cmd, b"from-player")
                guest.put(KEYS.cmd, b"from-guest")
                guest.put(KEYS.meas, b"guest-meas")
                for intruder in (impostor, anonymous):
                    intruder.put(KEYS.cmd, b"from-intruder")
                    intruder.put(KEYS.meas, b"intruder-meas")
                time.sleep(0.05)
            cmds = drain(got[KEYS.cmd], 5, timeout=3.0)
            meas = drain(got[KEYS.meas], 5, timeout=3.0)
            time.sleep(0.3)  # anything else in flight would arrive now
            cmds += drain(got[KEYS.cmd], 100, timeout=0.0)
            meas += drain(got[KEYS.meas], 100, timeout=0.0)
            vehicle_peers = {str(z) for z in veh.info.peers_zid()}
            expected_peers = {str(player.info.zid()), str(guest.info.zid())}
            intruder_peers = [list(s.info.peers_zid()) for s in (impostor, anonymous)]
    assert cmds == [b"from-player"] * 5  # the guest's commands are refused by the ACL
    assert meas == [b"guest-meas"] * 5  # the guest may publish data; intruders never arrive
    assert vehicle_peers == expected_peers  # no session for the impostor or the anonymous
    assert intruder_peers == [[], []]
    assert time.monotonic() - t_start < 20.0
