"""Every Zenoh key expression of a session, and nothing else builds one.

Data: ``activesense/<session>/<role>/<id>/<stream>``; liveliness:
``activesense/<session>/alive/<role>/<id>/<instance>`` (the instance id makes a restart visible
to watchers, docs/architecture.md, "Zenoh").

Roles: ``hw`` (what a robot's hardware publishes: the sim or a driver), ``robot``, ``fusion``,
``sim``, ``recorder``.
"""

from __future__ import annotations

import functools
import re
import uuid

ROOT = "activesense"
ROLES = ("hw", "robot", "fusion", "sim", "recorder")
_CHUNK = re.compile(r"^[A-Za-z0-9_\-.]+$")


def _check(*chunks: int | str) -> None:
    for c in chunks:
        if not _CHUNK.match(str(c)):
            raise ValueError(f"key chunk {c!r}: expected letters, digits, '_', '-' or '.'")


@functools.lru_cache(maxsize=8192)
def data(session: str, role: str, ident: int | str, stream: str) -> str:
    """``activesense/<session>/<role>/<id>/<stream>`` (checked once per distinct key)."""
    if role not in ROLES:
        raise ValueError(f"role {role!r}: expected one of {ROLES}")
    _check(session, ident, stream)
    return f"{ROOT}/{session}/{role}/{ident}/{stream}"


def session_all(session: str) -> str:
    """Every data key of a session (the recorder's subscription)."""
    _check(session)
    return f"{ROOT}/{session}/*/*/*"


def streams(session: str, role: str, stream: str) -> str:
    """One stream of every member of a role, e.g. every robot's proposal."""
    _check(session, stream)
    return f"{ROOT}/{session}/{role}/*/{stream}"


def alive(session: str, role: str, ident: int | str, instance: str | None = None) -> str:
    """Liveliness token key of one process (with a fresh instance id by default)."""
    if role not in ROLES:
        raise ValueError(f"role {role!r}: expected one of {ROLES}")
    instance = instance or uuid.uuid4().hex[:12]
    _check(session, ident, instance)
    return f"{ROOT}/{session}/alive/{role}/{ident}/{instance}"


def alive_all(session: str) -> str:
    _check(session)
    return f"{ROOT}/{session}/alive/**"


def parse(key: str) -> tuple[str, str, str, str]:
    """``(session, role, id, stream)`` of a data key; ValueError otherwise."""
    parts = str(key).split("/")
    if len(parts) != 5 or parts[0] != ROOT:
        raise ValueError(f"key {key!r}: expected {ROOT}/<session>/<role>/<id>/<stream>")
    return parts[1], parts[2], parts[3], parts[4]


def parse_alive(key: str) -> tuple[str, str, str, str]:
    """``(session, role, id, instance)`` of a liveliness key; ValueError otherwise."""
    parts = str(key).split("/")
    if len(parts) != 6 or parts[0] != ROOT or parts[2] != "alive":
        raise ValueError(f"key {key!r}: expected {ROOT}/<session>/alive/<role>/<id>/<instance>")
    return parts[1], parts[3], parts[4], parts[5]


def new_session_id() -> str:
    return uuid.uuid4().hex[:10]
