"""Credentials of a secure session (``activesense run --secure``), made for that session only.

:func:`prepare` writes into one folder (mode 0700):

- ``ca.pem``: a fresh certificate authority (ECDSA P-256). Its private key is never written:
  it signs the session's certificates in memory and is dropped, so nobody can mint another.
- ``router.pem`` / ``router.key``: the router's certificate (subjectAltName 127.0.0.1 and
  localhost, so that clients verify the name they connect to) and key.
- ``<role>-<id>.pem`` / ``.key`` / ``.password`` for every process of the session (recorder,
  fusion, sim, each robot): a client certificate whose common name is ``<role>/<id>`` (mutual
  TLS) and a random password of the Zenoh user ``<role>-<id>`` (user/password authentication).
- ``users.txt``: the router's user/password dictionary; ``acl.json``: the router's access-control
  policy (:func:`access_control`).

Every file is 0600 (readable by its owner only); :func:`discard` deletes all but ``ca.pem``
when the session ends. A process gets the folder's path and nothing
else on its command line; it reads its own password from its file (:func:`client_settings`),
so that no secret is on a command line, in a log or in the session's MCAP. A subject of the
policy needs both factors: the certificate's common name and the user name.

The policy (default deny; "ingress" is what a process sends to the router, "egress" what the
router forwards to it): robot i may put only under ``activesense/<sid>/robot/<i>/**``, the sim
(the hardware stand-in) under ``hw/**`` and ``sim/**``, the fusion center under
``fusion/0/**``, the recorder under ``recorder/0/**``; each declares only its own liveliness
token ``alive/<role>/<id>/*``; every process may subscribe (data and liveliness, with history)
to the whole session and receives the session's samples and tokens. No process queries or
declares a queryable (the runtime uses neither), so those are denied, as is everything outside
``activesense/<sid>/**`` (the admin space ``@/**`` included).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import secrets
import stat
from collections.abc import Iterable
from pathlib import Path

from activesense.runtime import keys

#: file names in the credentials folder
CA_CERT = "ca.pem"
ROUTER = "router"
USERS = "users.txt"
ACL = "acl.json"

#: validity of the session's certificates: a session is hours long; the clock may be off a bit
VALIDITY = dt.timedelta(days=7)
CLOCK_SKEW = dt.timedelta(hours=1)

#: roles that are single processes with id 0
SINGLE_ROLES = ("recorder", "fusion", "sim")


def members(scn) -> list[tuple[str, str]]:
    """``(role, id)`` of every process of the session ``scn``."""
    return [(r, "0") for r in SINGLE_ROLES] + [("robot", str(i)) for i in scn.robot_ids]


def stem(role: str, ident) -> str:
    """File stem and Zenoh user name of a process: ``<role>-<id>``."""
    if role not in keys.ROLES or role == "hw":
        raise ValueError(f"role {role!r}: expected one of recorder, fusion, sim, robot")
    keys.data("s", role, ident, "x")  # validates the id as a key chunk
    return f"{role}-{ident}"


def common_name(role: str, ident) -> str:
    """The certificate common name of a process (the ACL subject): ``<role>/<id>``."""
    stem(role, ident)
    return f"{role}/{ident}"


def paths(folder: str | Path, role: str, ident) -> dict[str, Path]:
    """``cert``, ``key``, ``password`` files of a process in ``folder``."""
    base = Path(folder) / stem(role, ident)
    return {
        "cert": base.with_suffix(".pem"),
        "key": base.with_suffix(".key"),
        "password": base.with_suffix(".password"),
    }


def router_paths(folder: str | Path) -> dict[str, Path]:
    folder = Path(folder)
    return {
        "ca": folder / CA_CERT,
        "cert": folder / f"{ROUTER}.pem",
        "key": folder / f"{ROUTER}.key",
        "users": folder / USERS,
        "acl": folder / ACL,
    }


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to a new file created 0600 (never readable by others, not even briefly)."""
    try:
        path.unlink()
    except FileNotFoundError:
        pass
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)  # whatever the umask


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "ActiveSense session"),
            x509.NameAttribute(NameOID.COMMON_NAME, cn),
        ]
    )


def _certificate(cn: str, issuer_name, issuer_key, *, ca: bool, san=()):
    """(certificate, private key) for ``cn``, signed by ``issuer_key`` (itself when None)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    subject = _name(cn)
    signer = key if issuer_key is None else issuer_key
    b = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject if issuer_name is None else issuer_name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - CLOCK_SKEW)
        .not_valid_after(now + VALIDITY)
        .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
    )
    b = b.add_extension(
        x509.KeyUsage(  # a CA signs certificates; a process's key agrees TLS keys
            digital_signature=True,
            content_commitment=False,
            key_encipherment=False,
            data_encipherment=False,
            key_agreement=not ca,
            key_cert_sign=bool(ca),
            crl_sign=bool(ca),
            encipher_only=False,
            decipher_only=False,
        ),
        critical=True,
    )
    if not ca:
        b = b.add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        b = b.add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(signer.public_key()),
            critical=False,
        )
        if san:
            b = b.add_extension(x509.SubjectAlternativeName(list(san)), critical=False)
    return b.sign(signer, hashes.SHA256()), key


def _pem_cert(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def access_control(session_id: str, procs: Iterable[tuple[str, str]]) -> dict:
    """The router's Zenoh ``access_control`` configuration of a session (see the module doc).

    Parameters
    ----------
    session_id : str
        The session id (second chunk of every key).
    procs : iterable of (role, id)
        The session's processes (:func:`members`).
    """
    keys.session_all(session_id)  # validates the id
    root = f"{keys.ROOT}/{session_id}"
    session = [f"{root}/**"]
    rules = [
        {
            # subscriptions (data, and liveliness with history: an interest the router answers
            # with the present tokens, no query) to anything of the session
            "id": "subscribe-session",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["declare_subscriber", "declare_liveliness_subscriber"],
            "key_exprs": session,
        },
        {
            # what the router forwards: samples, tokens, the subscriptions publishers match on
            "id": "receive-session",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["put", "declare_subscriber", "liveliness_token"],
            "key_exprs": session,
        },
    ]
    subjects, policies = [], []
    for role, ident in procs:
        s = stem(role, ident)
        if role == "sim":
            own = [f"{root}/hw/**", f"{root}/sim/**"]
        else:
            own = [f"{root}/{role}/{ident}/**"]
        rules.append(
            {
                "id": f"publish-{s}",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["put"],
                "key_exprs": own,
            }
        )
        rules.append(
            {
                "id": f"token-{s}",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["liveliness_token"],
                "key_exprs": [f"{root}/alive/{role}/{ident}/*"],
            }
        )
        subjects.append(
            {
                "id": f"subject-{s}",
                "cert_common_names": [common_name(role, ident)],
                "usernames": [s],
            }
        )
        policies.append(
            {
                "id": f"policy-{s}",
                "rules": ["subscribe-session", "receive-session", f"publish-{s}", f"token-{s}"],
                "subjects": [f"subject-{s}"],
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def prepare(folder: str | Path, session_id: str, scn) -> Path:
    """Create the credentials of session ``session_id`` of scenario ``scn`` in ``folder``.

    Returns the folder (absolute). Files already there from an earlier call are replaced.
    """
    from cryptography import x509

    folder = Path(folder).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    procs = members(scn)
    rp = router_paths(folder)
    ca_cert, ca_key = _certificate(f"ActiveSense CA {session_id}", None, None, ca=True)
    _write_private(rp["ca"], _pem_cert(ca_cert))
    san = [x509.IPAddress(ipaddress.ip_address("127.0.0.1")), x509.DNSName("localhost")]
    cert, key = _certificate("router", ca_cert.subject, ca_key, ca=False, san=san)
    _write_private(rp["cert"], _pem_cert(cert))
    _write_private(rp["key"], _pem_key(key))
    users = []
    for role, ident in procs:
        p = paths(folder, role, ident)
        cert, key = _certificate(common_name(role, ident), ca_cert.subject, ca_key, ca=False)
        _write_private(p["cert"], _pem_cert(cert))
        _write_private(p["key"], _pem_key(key))
        password = secrets.token_urlsafe(24)  # [A-Za-z0-9_-]: no ':' nor newline
        _write_private(p["password"], password.encode())
        users.append(f"{stem(role, ident)}:{password}\n")
    del ca_key
    _write_private(rp["users"], "".join(users).encode())
    acl = access_control(session_id, procs)
    _write_private(rp["acl"], json.dumps(acl, indent=1).encode())
    return folder


def discard(folder: str | Path) -> list[Path]:
    """Delete the session's secrets once it has ended: every private key, password and the
    router's user dictionary, and the other certificates and the policy with them, so that
    only the CA certificate (public: what the session's certificates were checked against)
    stays in ``folder``. Returns the files deleted."""
    folder = Path(folder)
    gone = []
    for f in sorted(folder.iterdir()) if folder.is_dir() else []:
        if f.name != CA_CERT and (f.is_file() or f.is_symlink()):
            f.unlink()
            gone.append(f)
    return gone


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


def check_private(path: str | Path) -> Path:
    """``path`` if it exists and no one but its owner may read it (like ssh with its keys);
    PermissionError otherwise, FileNotFoundError when missing."""
    path = Path(path)
    mode = path.stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise PermissionError(
            f"{path}: mode {stat.S_IMODE(mode):o}, expected no access for group and others"
        )
    return path


def router_settings(folder: str | Path) -> dict:
    """Zenoh configuration entries (path -> value) of the session's router."""
    folder = Path(folder)
    check_private(folder)
    rp = router_paths(folder)
    for p in rp.values():
        check_private(p)
    return {
        "transport/link/protocols": ["tls"],
        "transport/link/tls/root_ca_certificate": str(rp["ca"]),
        "transport/link/tls/listen_certificate": str(rp["cert"]),
        "transport/link/tls/listen_private_key": str(rp["key"]),
        "transport/link/tls/enable_mtls": True,
        "transport/auth/usrpwd/dictionary_file": str(rp["users"]),
        "access_control": json.loads(rp["acl"].read_text()),
    }


def client_settings(folder: str | Path, role: str, ident) -> dict:
    """Zenoh configuration entries (path -> value) of process ``role``/``ident``: its
    certificate and key (paths) and its user name and password (read from its file)."""
    folder = Path(folder)
    check_private(folder)
    p = paths(folder, role, ident)
    ca = check_private(Path(folder) / CA_CERT)
    for f in p.values():
        check_private(f)
    password = p["password"].read_text().strip()
    if not password:
        raise ValueError(f"{p['password']}: empty password file")
    return {
        "transport/link/protocols": ["tls"],
        "transport/link/tls/root_ca_certificate": str(ca),
        "transport/link/tls/connect_certificate": str(p["cert"]),
        "transport/link/tls/connect_private_key": str(p["key"]),
        "transport/link/tls/enable_mtls": True,
        "transport/auth/usrpwd/user": stem(role, ident),
        "transport/auth/usrpwd/password": password,
    }
