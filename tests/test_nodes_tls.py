"""TLS with client certificates (mTLS) and the access control list of docs/MIDDLEWARE.md
("TLS and access control"), run from the router's and the client's JSON5 files of the doc as
written, only the address and the certificate files changed: one router holds the ACL, every
role connects to it as a client with its own certificate, and the test checks each role
against the doc's table (puts and receipts per data key, liveliness tokens, the ``trial``
queryable), and that a client without a certificate, or with one from another CA, gets no
session."""

import contextlib
import json
import os
import queue
import re
import secrets
import select
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from auv_excite.middleware import contract as c
from auv_excite.middleware.zenoh_config import (
    ZenohConfigError,
    ZenohSettings,
    free_tcp_ports,
    open_session,
)

VEHICLE = "hydrolab300"
KEYS = c.Keys(VEHICLE)
DOC = Path(__file__).resolve().parent.parent / "docs" / "MIDDLEWARE.md"
OPENSSL = shutil.which("openssl") or shutil.which("/usr/bin/openssl")
DOC_ADDRESS = "tls/10.0.0.2:7447"
ALL = set(c.KINDS)
#: The doc's table: what each role may put, and which data keys it may subscribe to.
PUTS = {"player": {"cmd", "trial", "errors"}, "vehicle": {"meas", "truth", "errors"},
        "identifier": {"estimate", "errors"}, "guest": set(), "stranger": set()}  # fmt: skip
RECEIVES = {"player": {"meas"}, "vehicle": {"cmd", "trial"}, "identifier": ALL, "guest": ALL,
            "stranger": set()}  # fmt: skip
TOKEN = {"player": "player", "vehicle": "sim", "identifier": "identifier"}
WATCH_NODES = {"player", "vehicle", "identifier"}  # liveliness subscriber and query
NODE_NAMES = ("player", "sim", "identifier", "guest")


def doc_section() -> str:
    text = DOC.read_text()
    section = text[text.index("### TLS and access control\n") :]
    return section[: section.index("\n## ")]


def doc_configs() -> tuple[str, str]:
    """The router's and the player's JSON5 files from the TLS section of the doc."""
    blocks = re.findall(r"```json5\n(.*?)```", doc_section(), flags=re.S)
    assert len(blocks) == 2, "the TLS section should show the router's and the player's file"
    router, player = blocks
    assert 'mode: "router"' in router and "enable_mtls: true" in router
    assert "cert_common_names" in router
    assert 'mode: "client"' in player and "connect_certificate" in player
    assert DOC_ADDRESS in router and DOC_ADDRESS in player
    return router, player


def doc_acl() -> dict:
    """The doc's ``access_control`` object, parsed by zenoh from the router's file."""
    router, _ = doc_configs()
    return json.loads(zenoh.Config.from_json5(router).get_json("access_control"))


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


def drain(q: queue.Queue, n: int, timeout: float) -> list:
    """Up to ``n`` items from ``q``, waiting at most ``timeout`` seconds in all."""
    out, deadline = [], time.monotonic() + timeout
    while len(out) < n:
        try:
            out.append(q.get(timeout=max(0.0, deadline - time.monotonic())))
        except queue.Empty:
            break
    return out


@contextlib.contextmanager
def router_process(config: Path, timeout: float = 60.0):
    """``auv-excite router CONFIG`` until the block ends (SIGTERM)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "auv_excite", "router", str(config)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={k: v for k, v in os.environ.items() if k != "RUST_LOG"},  # zenoh logs to stdout
    )  # fmt: skip
    try:
        line, deadline = "", time.monotonic() + timeout
        while not line.startswith("zenoh router ") and time.monotonic() < deadline:
            ready, _, _ = select.select([proc.stdout], [], [], deadline - time.monotonic())
            line = proc.stdout.readline() if ready else ""
            if ready and not line:  # the router exited
                break
        if not line.startswith("zenoh router "):
            proc.terminate()  # reading stderr of a live router would wait for it to exit
            try:
                _, err = proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                _, err = proc.communicate()
            raise AssertionError(
                f"no router within {timeout} s: {line!r}, exit {proc.poll()}, {err}"
            )
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, proc.stderr.read()


class Lab:
    """A throwaway CA, the router's certificate and one per common name, and the doc's
    files rewritten for ``tls/127.0.0.1:<port>`` and these certificates."""

    def __init__(self, d: Path, names=("player", "vehicle", "identifier", "guest", "stranger")):
        self.d = d
        make_ca(d, "lab-ca")
        make_cert(d, "lab-ca", "router", "router", san="IP:127.0.0.1,DNS:localhost")
        for cn in names:
            make_cert(d, "lab-ca", cn, cn)
        make_ca(d, "other-ca")  # a certificate that claims to be the player, wrong CA
        make_cert(d, "other-ca", "player", "impostor")
        self.router_doc, self.player_doc = doc_configs()
        (port,) = free_tcp_ports(1)
        self.endpoint = f"tls/127.0.0.1:{port}"

    def _files(self, text: str, **names) -> str:
        for doc_name, real in names.items():
            text = text.replace(f'"{doc_name.replace("_", "-")}.pem"', f'"{self.d / real}"')
        return text.replace(DOC_ADDRESS, self.endpoint)

    def write(self, name: str, text: str) -> Path:
        path = self.d / f"{name}.json5"
        path.write_text(text)
        return path

    def router_file(self) -> Path:
        text = self._files(self.router_doc, router="router.pem", router_key="router-key.pem",
                           lab_ca="lab-ca.pem")  # fmt: skip
        return self.write("router", text)

    def client(self, cert: str, ca: str = "lab-ca.pem", **extra) -> ZenohSettings:
        text = self._files(self.player_doc, player=f"{cert}.pem", player_key=f"{cert}-key.pem",
                           lab_ca=ca)  # fmt: skip
        return ZenohSettings(config_file=str(self.write(f"client-{cert}", text)), extra=extra)

    def no_cert_client(self) -> ZenohSettings:
        """A TLS client that checks the router but presents no certificate of its own."""
        text = re.sub(r"\n\s*(connect_certificate|enable_mtls):[^\n]*", "", self.player_doc)
        assert "connect_private_key" not in text and "enable_mtls" not in text
        return ZenohSettings(config_file=str(self.write("nocert", self._files(text,
                             lab_ca="lab-ca.pem"))))  # fmt: skip


def doc_table() -> dict[str, tuple[set, set, str | None]]:
    """The doc's role table: role -> (keys it may put, keys it may receive, its token)."""
    table = {}
    for line in doc_section().splitlines():
        m = re.match(r"^\| `(\w+)` \|(.*)$", line)
        if not m:
            continue
        cells = [cell.strip() for cell in m.group(2).split("|")]
        puts, receives, _, liveliness = cells[:4]
        words = lambda cell: set(re.findall(r"`([\w@/<>*]+)`", cell))
        token = re.search(r"token `@node/(\w+)`", liveliness)
        table[m.group(1)] = (
            words(puts) & ALL,
            ALL if "every data key" in receives else words(receives) & ALL,
            token.group(1) if token else None,
        )
    return table


def test_the_tests_table_is_the_docs_and_the_doc_acl_names_each_role_once():
    assert doc_table() == {
        role: (PUTS[role], RECEIVES[role], TOKEN.get(role))
        for role in ("player", "vehicle", "identifier", "guest")
    }
    acl = doc_acl()
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects == {r: [r] for r in ("player", "vehicle", "identifier", "guest")}
    rules = {r["id"] for r in acl["rules"]}
    assert all(set(policy["rules"]) <= rules for policy in acl["policies"])
    assert all(r["permission"] == "allow" for r in acl["rules"])
    assert "auv-excite router router.json5" in doc_section()


def wait_until(predicate, timeout: float = 15.0) -> bool:
    """Poll ``predicate`` every 50 ms until it holds or ``timeout`` seconds have passed."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


# session name -> (certificate, role); two guests share one certificate, one is a peer
SESSIONS = {
    "player": ("player", "player"), "vehicle": ("vehicle", "vehicle"),
    "identifier": ("identifier", "identifier"), "guest": ("guest", "guest"),
    "guest_peer": ("guest", "guest"), "stranger": ("stranger", "stranger"),
}  # fmt: skip
ROLE = {name: role for name, (_, role) in SESSIONS.items()}
PATHS = ("pub", "put")  # a declared publisher, as the nodes use; Session.put
SETTLE = 0.5  # [s] after everything expected has arrived, for anything that should not


def allowed_puts(receiver: str, receiver_role: str) -> set:
    """(sender, path, kind) that ``receiver`` may get from the other sessions."""
    return {(s, path, k) for s, r in ROLE.items() if s != receiver for path in PATHS
            for k in PUTS[r] & RECEIVES[receiver_role]}  # fmt: skip


def sample_kind(s) -> str:
    return "PUT" if s.kind == zenoh.SampleKind.PUT else "DELETE"


class Recorder:
    """Everything the sessions' subscribers get: (receiver, subscription, sender, path,
    kind, sample kind); the sender and the path ride in the attachment."""

    def __init__(self):
        self.q: queue.Queue = queue.Queue()
        self.got: list = []

    def sample(self, receiver: str, sub: str):
        def cb(s):
            sender, _, path = s.attachment.to_bytes().decode().partition(":")
            kind = str(s.key_expr).rpartition("/")[2]
            self.q.put((receiver, sub, sender, path, kind, sample_kind(s)))

        return cb

    def token(self, receiver: str):
        return lambda s: self.q.put((receiver, "token", str(s.key_expr), "", "", sample_kind(s)))

    def received(self, receiver: str, sub: str, sample_kind: str = "PUT") -> set:
        """(sender, path, kind) that ``receiver``'s subscription ``sub`` got from others."""
        self.got += drain(self.q, 100_000, timeout=0.0)
        return {(frm, path, kind) for rcv, w, frm, path, kind, sk in self.got
                if (rcv, w, sk) == (receiver, sub, sample_kind) and frm != receiver}  # fmt: skip

    def tokens(self, receiver: str) -> set:
        self.got += drain(self.q, 100_000, timeout=0.0)
        return {key for rcv, w, key, _, _, sk in self.got
                if (rcv, w, sk) == (receiver, "token", "PUT")}  # fmt: skip


def replies_of(answers) -> list[str]:
    return [r.ok.payload.to_bytes().decode() for r in answers if r.ok is not None]


def others(keys, name: str) -> set:
    """The tokens in ``keys`` that session ``name`` did not declare itself."""
    return {k for k in keys if not k.startswith(f"auv/from-{name}/")}


@pytest.mark.skipif(OPENSSL is None, reason="no openssl executable to make test certificates")
def test_each_role_may_do_what_the_doc_table_says_and_nothing_else(tmp_path):
    t_start = time.monotonic()
    lab = Lab(tmp_path)
    rec = Recorder()
    with router_process(lab.router_file()), contextlib.ExitStack() as stack:

        def session(cert: str, peer: bool = False):
            return stack.enter_context(open_session(lab.client(cert, **(
                {"mode": "peer"} if peer else {}))))  # fmt: skip

        # each role twice: one session subscribes, declares its tokens and queryable and
        # uses Session.put/get; one declares publishers and a querier (a session that has
        # declared a publisher on a key sends nothing there, by Session.put either, while
        # it knows of no subscriber: the first kind reaches the router whatever the role)
        ses = {name: session(cert, "peer" in name) for name, (cert, _) in SESSIONS.items()}
        pub_ses = {name: session(cert, "peer" in name) for name, (cert, _) in SESSIONS.items()}
        watcher, player_wild = session("guest"), session("player")
        keep = []  # declared entities live until the sessions close
        for name, s in ses.items():
            keep += [s.declare_subscriber(KEYS.key(k), rec.sample(name, "key")) for k in c.KINDS]
            if RECEIVES[ROLE[name]] == ALL:  # as the identifier node subscribes
                keep.append(s.declare_subscriber(KEYS.all, rec.sample(name, "all")))
            keep.append(
                s.liveliness().declare_subscriber("auv/*/@node/*", rec.token(name), history=True)
            )
            keep += [s.liveliness().declare_token(f"auv/from-{name}/@node/{n}")
                     for n in NODE_NAMES]  # fmt: skip
            keep.append(s.declare_queryable(KEYS.trial, lambda q, n=name: q.reply(KEYS.trial, n)))
        keep.append(watcher.declare_subscriber(KEYS.all, rec.sample("watcher", "all")))
        keep.append(player_wild.declare_subscriber(KEYS.all, rec.sample("player_wild", "all")))
        pubs = {(n, k): s.declare_publisher(KEYS.key(k)) for n, s in pub_ses.items()
                for k in c.KINDS}  # fmt: skip
        queriers = {n: s.declare_querier(KEYS.trial, timeout=5.0) for n, s in pub_ses.items()}
        # ready: every allowed publisher knows of a subscriber (the watcher takes every
        # key), the identifier's querier of the player's queryable, and the tokens are out
        allowed_tokens = {f"auv/from-{s}/@node/{TOKEN[r]}" for s, r in ROLE.items() if r in TOKEN}
        assert wait_until(
            lambda: all(p.matching_status.matching for (n, k), p in pubs.items()
                        if k in PUTS[ROLE[n]])
            and queriers["identifier"].matching_status.matching
            and all(others(rec.tokens(n), n) == others(allowed_tokens, n)
                    for n in ses if ROLE[n] in WATCH_NODES)
        )  # fmt: skip
        replies, tokens = {}, {}
        for name, s in ses.items():
            for kind in c.KINDS:
                s.put(KEYS.key(kind), name, attachment=f"{name}:put")
                s.delete(KEYS.key(kind), attachment=f"{name}:put")
        for (name, _), pub in pubs.items():
            pub.put(name, attachment=f"{name}:pub")
            pub.delete(attachment=f"{name}:pub")
        for name, s in ses.items():
            replies[name] = replies_of(s.get(KEYS.trial, timeout=5.0))
            replies[name] += replies_of(queriers[name].get())
            tokens[name] = {str(r.ok.key_expr) for r in
                            s.liveliness().get("auv/*/@node/*", timeout=5.0) if r.ok}  # fmt: skip
        receivers = [(name, "key", ROLE[name]) for name in ses]
        receivers += [(name, "all", ROLE[name]) for name in ses if RECEIVES[ROLE[name]] == ALL]
        receivers.append(("watcher", "all", "guest"))
        assert wait_until(
            lambda: all(rec.received(n, sub) >= allowed_puts(n, r) for n, sub, r in receivers)
        )
        time.sleep(SETTLE)

    # every put from each role's certificate reaches a guest exactly when the table allows it,
    # and each role receives exactly its keys from the others
    for name, sub, role in receivers:
        assert rec.received(name, sub) == allowed_puts(name, role), (name, sub)
    assert rec.received("player_wild", "all") == set()  # not within auv/*/meas: refused whole
    for name in [*ROLE, "watcher"]:  # nobody may delete
        assert rec.received(name, "key", "DELETE") | rec.received(name, "all", "DELETE") == set()
    # liveliness: each node's own token only, seen by the three nodes only
    for name, role in ROLE.items():
        expected = others(allowed_tokens, name) if role in WATCH_NODES else set()
        assert others(rec.tokens(name), name) == expected, name
        assert others(tokens[name], name) == expected, name
    # the trial queryable: the identifier's query (get and querier) reaches the player's only
    for name in ses:
        answers = [x for x in replies[name] if x != name]
        assert answers == (["player", "player"] if name == "identifier" else []), name
    # what a session does with itself never reaches the router: a guest hears its own puts,
    # answers its own query and sees its own tokens
    own = {k for rcv, w, frm, path, k, sk in rec.got
           if rcv == frm == "guest" and (w, path, sk) == ("key", "put", "PUT")}  # fmt: skip
    assert own == ALL
    assert replies["guest"] == ["guest"]
    assert tokens["guest"] == {f"auv/from-guest/@node/{n}" for n in NODE_NAMES}
    assert time.monotonic() - t_start < 60.0


@pytest.mark.skipif(OPENSSL is None, reason="no openssl executable to make test certificates")
@pytest.mark.parametrize("rule", [True, False])
def test_subscribers_seen_is_what_lets_a_declared_publisher_send(tmp_path, rule):
    """A session that has declared a publisher on a key sends nothing there, by the
    publisher or by Session.put, while it knows of no subscriber; without the doc's
    ``subscribers_seen`` rule the router never tells it of one. A session without a
    publisher on the key sends its Session.put to the router either way."""
    lab = Lab(tmp_path, names=("player", "vehicle"))
    acl = doc_acl()
    if not rule:
        for policy in acl["policies"]:
            policy["rules"] = [r for r in policy["rules"] if r != "subscribers_seen"]
    router = ZenohSettings(config_file=str(lab.router_file()), extra={"access_control": acl})
    got: queue.Queue = queue.Queue()
    with (
        open_session(router),
        open_session(lab.client("vehicle")) as vehicle,
        open_session(lab.client("player")) as player,
        open_session(lab.client("player")) as plain,
    ):
        vehicle.declare_subscriber(KEYS.cmd, lambda s: got.put(s.payload.to_bytes()))
        pub = player.declare_publisher(KEYS.cmd)
        # ready: the router knows the vehicle's subscription (a plain put gets through)
        assert wait_until(lambda: plain.put(KEYS.cmd, b"probe") or not got.empty())
        assert (
            wait_until(lambda: pub.matching_status.matching, timeout=15.0 if rule else 1.0) is rule
        )
        for _ in range(3):
            pub.put(b"publisher")
            player.put(KEYS.cmd, b"put beside a publisher")
            plain.put(KEYS.cmd, b"put")
        sent = [b"publisher", b"put", b"put beside a publisher"] if rule else [b"put"]
        arrived = []
        wait_until(lambda: arrived.extend(drain(got, 100, 0.0)) or
                   len([a for a in arrived if a != b"probe"]) >= 3 * len(sent))  # fmt: skip
        time.sleep(SETTLE)
        arrived += drain(got, 100, 0.0)
    assert sorted(a for a in arrived if a != b"probe") == sorted(sent * 3)


@pytest.mark.skipif(OPENSSL is None, reason="no openssl executable to make test certificates")
def test_a_client_without_a_certificate_from_the_lab_ca_gets_no_session(tmp_path):
    lab = Lab(tmp_path, names=("player",))
    with router_process(lab.router_file()):
        with open_session(lab.client("player")) as player:
            assert len(player.info.routers_zid()) == 1
        for settings in (lab.client("impostor"), lab.no_cert_client()):
            with pytest.raises(ZenohConfigError, match="Unable to connect"):
                open_session(settings)
