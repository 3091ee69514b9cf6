"""``activesense run --secure``: the whole session over mutual TLS, user/password and the
router's access control gives the same estimates as a plain session with the same seed, no
secret is on a command line, in an environment, a log, the summary or the MCAP, and when the
session ends its secrets are deleted (only the CA certificate stays)."""

from __future__ import annotations

import stat
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from sessiontools import alive, check_mcap, children_of, popen_cli, run_cli

from activesense.runtime import bus
from activesense.runtime import scenario as scmod
from activesense.runtime.summary import by_type, read

STEPS, SEED = 20, 5
MEMBERS = 6  # recorder, fusion, 3 robots, sim


def _proc_bytes(pid: int, name: str) -> bytes:
    try:
        return Path(f"/proc/{pid}/{name}").read_bytes()
    except OSError:
        return b""


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    base = tmp_path_factory.mktemp("secure")
    plain, secure = base / "plain", base / "secure"
    args = ["run", "default", "--steps", STEPS, "--seed", SEED, "--quiet"]
    r = run_cli(*args, "--out", plain)
    assert r.returncode == 0, r.stderr
    p = popen_cli(*args, "--secure", "--out", secure)
    seen: dict[int, tuple[bytes, bytes]] = {}  # pid -> (cmdline, environ), while they run
    during = None  # the secrets, read while the session runs (it deletes them at its end)
    deadline = time.monotonic() + 60
    while len(seen) < MEMBERS and p.poll() is None and time.monotonic() < deadline:
        for k in children_of(p.pid):
            if k not in seen and alive(k):
                cmd = _proc_bytes(k, "cmdline")
                if b"--session" in cmd.split(b"\0"):  # exec'd (not the launcher's fork yet)
                    seen[k] = (cmd, _proc_bytes(k, "environ"))
        time.sleep(0.005)  # polling /proc for processes to appear; no message to wait on
    if p.poll() is None:  # every process is up, so the credentials are all written
        during = _secrets(secure / "credentials")
    launcher = (_proc_bytes(p.pid, "cmdline"), _proc_bytes(p.pid, "environ"))
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert during is not None, "the session ended before its credentials could be read"
    return {
        "plain": plain,
        "secure": secure,
        "procs": seen,
        "launcher": launcher,
        "output": (out + err).encode(),
        "secrets": during,
    }


def _beliefs(path: Path, typ: str) -> dict:
    t = by_type(read(path, types=(typ,), viz=False)["wire"])[typ]
    return {key: envs[0].msg for key, envs in t.items()}


def test_a_secure_session_gives_the_plain_session_s_estimates(sessions):
    scn = scmod.load(sessions["secure"] / "scenario.json")
    check_mcap(sessions["secure"] / "session.mcap", scn)  # every channel, every step
    for typ, fields in (("target_belief", ("x_post", "P_post")), ("posterior", ("x", "P"))):
        a = _beliefs(sessions["plain"] / "session.mcap", typ)
        b = _beliefs(sessions["secure"] / "session.mcap", typ)
        assert sorted(a) == sorted(b) and len(a) == STEPS, typ
        for key in a:
            for f in fields:
                np.testing.assert_allclose(
                    getattr(b[key], f), getattr(a[key], f), rtol=1e-12, atol=1e-12, err_msg=key
                )


def test_credentials_are_owner_only_and_children_get_only_the_folder(sessions):
    folder = sessions["secure"] / "credentials"
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    for f in folder.iterdir():
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    procs = sessions["procs"]
    assert len(procs) == MEMBERS, [c for c, _ in procs.values()]
    for cmd, _ in procs.values():
        argv = cmd.split(b"\0")
        assert argv[argv.index(b"--credentials") + 1] == str(folder).encode()
        assert b"--mode" not in argv  # clients of the router, which enforces the policy
        assert any(a.startswith(b"tls/127.0.0.1:") for a in argv)


def _secrets(folder: Path) -> list[bytes]:
    """Every password, and every private key as PEM body lines and as its raw scalar."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    out = []
    for f in folder.glob("*.password"):
        out.append(f.read_bytes().strip())
    for f in folder.glob("*.key"):
        pem = f.read_bytes()
        out += [line for line in pem.splitlines() if line and not line.startswith(b"-----")]
        key = serialization.load_pem_private_key(pem, None)
        assert isinstance(key, ec.EllipticCurvePrivateKey), f
        out.append(key.private_numbers().private_value.to_bytes(32, "big"))
    assert len(out) >= 6 + 7 * 2
    return out


def _mcap_records(path: Path) -> bytes:
    """Every field of every record of an MCAP file, its chunks decompressed (the file is
    zstd-compressed: a secret in it would not show in its raw bytes)."""
    import dataclasses

    from mcap.stream_reader import StreamReader

    out = []
    with open(path, "rb") as f:
        for rec in StreamReader(f).records:
            for field in dataclasses.fields(rec):
                v = getattr(rec, field.name)
                out.append(v if isinstance(v, bytes | bytearray) else repr(v).encode())
    return b"\n".join(out)


def test_secrets_are_deleted_when_the_session_ends(sessions):
    folder = sessions["secure"] / "credentials"
    assert sorted(f.name for f in folder.iterdir()) == ["ca.pem"]
    assert (folder / "ca.pem").read_bytes().startswith(b"-----BEGIN CERTIFICATE-----")
    # and no file left anywhere in the session's folder holds one of them
    for f in sessions["secure"].rglob("*"):
        if f.is_file():
            data = f.read_bytes()
            assert not any(s in data for s in sessions["secrets"]), f


def test_no_secret_leaks_into_logs_summary_mcap_or_process_arguments(sessions):
    secure = sessions["secure"]
    secrets = sessions["secrets"]
    places = {str(p): p.read_bytes() for p in (secure / "logs").iterdir()}
    for name in ("summary.json", "session.mcap", "scenario.json"):
        places[name] = (secure / name).read_bytes()
    places["session.mcap, decompressed"] = _mcap_records(secure / "session.mcap")
    places["launcher output"] = sessions["output"]
    places["launcher cmdline/environ"] = b"\n".join(sessions["launcher"])
    for pid, (cmd, env) in sessions["procs"].items():
        places[f"pid {pid} cmdline/environ"] = cmd + b"\n" + env
    assert places["session.mcap, decompressed"].count(b"target_belief") >= STEPS
    for where, data in places.items():
        for s in secrets:
            assert s not in data, f"secret material in {where}"


def test_secure_never_falls_back_to_a_plain_router(tmp_path):
    """--secure with --connect tcp/...: the router there knows neither the session's CA nor its
    policy; the session must fail, not run unprotected."""
    cfg, endpoint = bus.router_config()
    with zenoh.open(cfg):
        r = run_cli("run", "--secure", "--steps", 3, "--connect", endpoint, "--out", tmp_path / "o")
    assert r.returncode != 0
    assert "TLS" in r.stderr or "--connect" in r.stderr, r.stderr
