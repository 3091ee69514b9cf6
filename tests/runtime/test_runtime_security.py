"""Security of a session on real Zenoh (loopback): what security.prepare writes, who may
connect to the secure router, and what the access control lets each process publish.

Waits are on the messages themselves: a denied sample is published *before* an allowed one
from the same session over the same link, so once the allowed one has arrived the denied one
would have too (one link, in order)."""

from __future__ import annotations

import json
import queue
import stat
import time
import types

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from activesense.runtime import bus, keys, security

SID = "sec1"
SCN = types.SimpleNamespace(robot_ids=[0, 1, 2])


def _mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture(scope="module")
def creds(tmp_path_factory):
    return security.prepare(tmp_path_factory.mktemp("sec") / "credentials", SID, SCN)


@pytest.fixture(scope="module")
def router(creds):
    cfg, endpoint = bus.router_config(credentials=creds)
    with zenoh.open(cfg):
        yield endpoint


def _client(endpoint, settings: dict, timeout_ms=1000) -> zenoh.Config:
    cfg = bus.client_config([endpoint])
    cfg.insert_json5("connect/timeout_ms", json.dumps(timeout_ms))
    for k, v in settings.items():
        cfg.insert_json5(k, json.dumps(v))
    return cfg


def _open_as(router, creds, role, ident) -> bus.Bus:
    return bus.Bus(bus.session_config([router], credentials=creds, role=role, ident=ident))


# --------------------------------------------------------------------------------------------
# The files
# --------------------------------------------------------------------------------------------


def test_prepare_writes_owner_only_files_one_certificate_per_process(creds):
    assert _mode(creds) == 0o700
    files = sorted(p.name for p in creds.iterdir())
    procs = ["fusion-0", "recorder-0", "robot-0", "robot-1", "robot-2", "sim-0"]
    want = {"acl.json", "ca.pem", "router.key", "router.pem", "users.txt"}
    want |= {f"{p}.{ext}" for p in procs for ext in ("key", "pem", "password")}
    assert set(files) == want  # no CA private key: nobody can mint another certificate
    for p in creds.iterdir():
        assert _mode(p) == 0o600, p
    ca = x509.load_pem_x509_certificate((creds / "ca.pem").read_bytes())
    for name, cn in [("robot-1", "robot/1"), ("sim-0", "sim/0"), ("router", "router")]:
        cert = x509.load_pem_x509_certificate((creds / f"{name}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == cn
        cert.verify_directly_issued_by(ca)  # raises if not signed by the session's CA
    passwords = {p: (creds / f"{p}.password").read_text() for p in procs}
    assert len(set(passwords.values())) == len(procs)  # one each
    users = dict(line.split(":", 1) for line in (creds / "users.txt").read_text().splitlines())
    assert users == passwords


def test_a_key_readable_by_others_is_refused(tmp_path):
    folder = security.prepare(tmp_path / "c", "s9", types.SimpleNamespace(robot_ids=[1]))
    security.client_settings(folder, "robot", 1)
    key = folder / "robot-1.key"
    key.chmod(0o644)
    with pytest.raises(PermissionError, match="robot-1.key"):
        security.client_settings(folder, "robot", 1)
    key.chmod(0o600)
    folder.chmod(0o755)
    with pytest.raises(PermissionError):
        security.router_settings(folder)


def test_secure_configs_refuse_what_would_bypass_the_router(creds):
    with pytest.raises(ValueError, match="peer"):
        bus.session_config(["tls/127.0.0.1:1"], mode="peer", credentials=creds, role="sim")
    with pytest.raises(ValueError, match="TLS"):
        bus.session_config(["tcp/127.0.0.1:1"], credentials=creds, role="sim", ident=0)
    with pytest.raises(ValueError, match="gossip"):
        bus.router_config(credentials=creds, gossip=True)
    cfg, endpoint = bus.router_config(credentials=creds)
    assert endpoint.startswith("tls/127.0.0.1:")
    assert json.loads(cfg.get_json("listen/endpoints")) == [endpoint]
    assert json.loads(cfg.get_json("access_control/default_permission")) == "deny"


# --------------------------------------------------------------------------------------------
# Who may connect
# --------------------------------------------------------------------------------------------


def _refused(cfg) -> bool:
    try:
        s = zenoh.open(cfg)
    except zenoh.ZError:
        return True
    s.close()
    return False


def test_the_right_credentials_connect(router, creds):
    s = security.client_settings(creds, "robot", 1)
    assert not _refused(_client(router, s, timeout_ms=10_000))


def test_plain_tcp_is_refused(router):
    assert _refused(_client("tcp/" + router.split("/", 1)[1], {}))


def test_tls_without_a_client_certificate_is_refused(router, creds):
    good = security.client_settings(creds, "robot", 1)
    no_cert = {k: v for k, v in good.items() if "connect_" not in k and "mtls" not in k}
    assert _refused(_client(router, no_cert))


@pytest.mark.parametrize("password", [None, "wrong-password"], ids=["none", "wrong"])
def test_a_certificate_without_the_right_password_is_refused(router, creds, password):
    s = security.client_settings(creds, "robot", 1)
    if password is None:
        s = {k: v for k, v in s.items() if "usrpwd" not in k}
    else:
        s["transport/auth/usrpwd/password"] = password
    assert _refused(_client(router, s))


def test_a_certificate_of_another_session_is_refused(router, creds, tmp_path):
    other = security.prepare(tmp_path / "o", "s2", types.SimpleNamespace(robot_ids=[1]))
    s = security.client_settings(other, "robot", 1)
    s["transport/link/tls/root_ca_certificate"] = str(creds / "ca.pem")
    s["transport/auth/usrpwd/password"] = (creds / "robot-1.password").read_text()
    assert _refused(_client(router, s))


# --------------------------------------------------------------------------------------------
# What each may publish
# --------------------------------------------------------------------------------------------


class Watcher:
    """The recorder's rights (subscribes to the whole session): every sample and token."""

    def __init__(self, b: bus.Bus):
        self.samples: queue.Queue = queue.Queue()
        self.tokens: queue.Queue = queue.Queue()
        b.subscribe(f"{keys.ROOT}/{SID}/**", lambda k, p: self.samples.put((k, p)))
        b.watch_alive(SID, lambda k, up: self.tokens.put((k, up)))

    @staticmethod
    def until(box: queue.Queue, want, timeout=10.0) -> list:
        """Everything received up to and including ``want``; queue.Empty at the deadline."""
        got, deadline = [], time.monotonic() + timeout
        while True:
            item = box.get(timeout=max(0.0, deadline - time.monotonic()))
            got.append(item)
            if item == want:
                return got


def _first_through(pub: bus.Bus, watcher: Watcher, key: str) -> None:
    """Publish on ``key`` until the watcher gets it (the subscription has reached the
    publisher); drains the watcher."""
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        pub.publish(key, b"hello")
        try:
            Watcher.until(watcher.samples, (key, b"hello"), timeout=0.2)
            break
        except queue.Empty:
            continue
    else:
        raise AssertionError(f"{key}: never delivered")
    while not watcher.samples.empty():
        watcher.samples.get()


def test_robot_1_publishes_only_under_its_own_keys(router, creds):
    own = keys.data(SID, "robot", 1, "report")
    forbidden = [
        keys.data(SID, "robot", 2, "report"),
        keys.data(SID, "robot", 2, "command"),
        keys.data(SID, "fusion", 0, "target"),
        keys.data(SID, "hw", 1, "sensing"),
        keys.data(SID, "sim", 0, "truth"),
        keys.data(SID, "recorder", 0, "stats"),
        "activesense/othersession/robot/1/report",
    ]
    wildcards = [f"{keys.ROOT}/{SID}/robot/*/report", f"{keys.ROOT}/{SID}/**"]  # reach robot 2
    with _open_as(router, creds, "recorder", 0) as rec, _open_as(router, creds, "robot", 1) as r1:
        w = Watcher(rec)
        _first_through(r1, w, own)
        for k in forbidden:
            r1.publish(k, b"forged")
        for k in wildcards:
            r1.session.put(k, b"forged")
        r1.publish(own, b"end")
        got = Watcher.until(w.samples, (own, b"end"))
        assert got == [(own, b"end")]  # nothing forged got through, its own key did

        bad = keys.alive(SID, "robot", 2)
        r1.token(bad)
        good = keys.alive(SID, "robot", 1)
        r1.token(good)
        got = Watcher.until(w.tokens, (good, True))
        assert (bad, True) not in got


def test_the_sim_and_the_fusion_center_publish_their_own_roles_only(router, creds):
    with (
        _open_as(router, creds, "recorder", 0) as rec,
        _open_as(router, creds, "sim", 0) as sim,
        _open_as(router, creds, "fusion", 0) as fus,
    ):
        w = Watcher(rec)
        _first_through(sim, w, keys.data(SID, "hw", 1, "sensing"))
        sim.publish(keys.data(SID, "robot", 1, "command"), b"forged")
        sim.publish(keys.data(SID, "fusion", 0, "posterior"), b"forged")
        sim.publish(keys.data(SID, "sim", 0, "truth"), b"end")
        got = Watcher.until(w.samples, (keys.data(SID, "sim", 0, "truth"), b"end"))
        assert [p for _, p in got] == [b"end"]

        _first_through(fus, w, keys.data(SID, "fusion", 0, "target"))
        fus.publish(keys.data(SID, "fusion", 1, "target"), b"forged")
        fus.publish(keys.data(SID, "robot", 0, "report"), b"forged")
        fus.publish(keys.data(SID, "hw", 0, "sensing"), b"forged")
        fus.publish(keys.data(SID, "fusion", 0, "posterior"), b"end")
        got = Watcher.until(w.samples, (keys.data(SID, "fusion", 0, "posterior"), b"end"))
        assert [p for _, p in got] == [b"end"]


def test_one_process_certificate_with_another_s_password_has_no_rights(router, creds):
    """A subject needs both factors: robot 1's certificate with robot 2's user and password
    connects (both are valid) but matches no policy, so it can neither publish nor receive."""
    s = security.client_settings(creds, "robot", 1)
    s["transport/auth/usrpwd/user"] = "robot-2"
    s["transport/auth/usrpwd/password"] = (creds / "robot-2.password").read_text()
    own2 = keys.data(SID, "robot", 2, "report")
    with (
        _open_as(router, creds, "recorder", 0) as rec,
        _open_as(router, creds, "robot", 2) as r2,
        bus.Bus(_client(router, s, timeout_ms=10_000)) as mixed,
    ):
        w = Watcher(rec)
        seen: queue.Queue = queue.Queue()
        mixed.subscribe(f"{keys.ROOT}/{SID}/**", lambda k, p: seen.put((k, p)))
        _first_through(r2, w, own2)
        for k in (own2, keys.data(SID, "robot", 1, "report")):
            mixed.publish(k, b"forged")
        r2.publish(own2, b"end")
        assert Watcher.until(w.samples, (own2, b"end")) == [(own2, b"end")]
        got = []
        while not seen.empty():
            got.append(seen.get()[1])
        # only its own forgeries, delivered inside its own session; none of robot 2's samples
        assert set(got) <= {b"forged"}, got


def test_private_key_is_an_ec_key_owned_by_its_process(creds):
    """The key file matches its certificate (the process can prove its common name)."""
    from cryptography.hazmat.primitives import serialization

    key = serialization.load_pem_private_key((creds / "robot-1.key").read_bytes(), None)
    cert = x509.load_pem_x509_certificate((creds / "robot-1.pem").read_bytes())
    assert isinstance(key, ec.EllipticCurvePrivateKey)
    assert key.public_key().public_numbers() == cert.public_key().public_numbers()


def test_liveliness_history_reaches_a_later_watcher(router, creds):
    """The sim waits on tokens declared before it subscribed (history): allowed."""
    with _open_as(router, creds, "robot", 0) as r0:
        r0.token(keys.alive(SID, "robot", 0))
        with _open_as(router, creds, "sim", 0) as sim:
            watcher = bus.AliveSet().attach(sim, SID)
            assert watcher.wait_for([("robot", "0")], timeout=10) == set()


def test_queries_are_denied(router, creds):
    """The runtime neither queries nor serves queries: nobody may (the admin space neither)."""
    key = keys.data(SID, "robot", 2, "report")
    with _open_as(router, creds, "robot", 2) as r2, _open_as(router, creds, "robot", 1) as r1:
        watcher = bus.AliveSet().attach(r1, SID)
        q = r2.session.declare_queryable(key, lambda query: query.reply(key, b"answer"))
        r2.token(keys.alive(SID, "robot", 2))  # after the queryable, on the same link
        try:
            assert watcher.wait_for([("robot", "2")], timeout=10) == set()
            replies = list(r1.session.get(key, timeout=2.0))
            admin = list(r1.session.get("@/**", timeout=2.0))
        finally:
            q.undeclare()
        assert [r for r in replies if r.ok is not None] == []
        own = str(r1.session.zid())  # a session answers its own admin queries locally
        assert all(str(r.ok.key_expr).startswith(f"@/{own}/") for r in admin), admin
