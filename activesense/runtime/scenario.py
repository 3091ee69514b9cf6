"""Scenarios: TOML files loaded into frozen, validated dataclasses.

An unknown key or a bad value raises :class:`ScenarioError` naming the key (dotted path),
so ``activesense run`` exits 2 before any process starts. The launcher writes the resolved
scenario as JSON into the output folder and every process loads that same file, so every
process sees the same numbers.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from activesense.errors import NO_VALUE, ScenarioError

__all__ = [
    "Scenario", "ScenarioError", "apply_overrides", "available", "from_dict", "load", "save_json",
    "to_dict",
]  # fmt: skip

MODALITIES = ("distance", "bearing", "both")
RESPAWN = ("never", "on-failure")
#: the CL update methods of :func:`activesense.cl.cl_update` (its ``METHODS``; a test holds
#: the two equal, without importing the numerical package here)
CL_METHODS = ("qr-modified", "qr-standard", "batch", "sequential", "information")
ROLES = ("tracker", "multistep", "formation", "cl", "replay")
#: the target motion models: ou (Ornstein-Uhlenbeck velocity, bounded speed), cv (the
#: constant-velocity model of Eq. (3.83), velocity a random walk), static
TARGET_MODELS = ("ou", "cv", "static")


def _f(doc: str, default, check=None, kind=None):
    return field(default=default, metadata={"doc": doc, "check": check, "kind": kind})


def _pos(v):
    return None if v > 0 else "must be > 0"


def _nonneg(v):
    return None if v >= 0 else "must be >= 0"


def _frac(v):
    return None if 0 < v < 1 else "must be in (0, 1)"


@dataclass(frozen=True)
class TargetSpec:
    enabled: bool = _f("a target to track", True)
    model: str = _f(
        "target motion model: ou (Ornstein-Uhlenbeck velocity, dv = -v/tau dt + sqrt(q) dW: "
        "stationary speed std sqrt(q tau / 2) per axis), cv (constant velocity, Eq. 3.83: the "
        "velocity a random walk, its speed unbounded in time) or static",
        "ou",
        lambda v: None if v in TARGET_MODELS else f"expected one of {TARGET_MODELS}",
    )
    q: float = _f("process noise intensity of the velocity (ou, cv), m^2/s^3", 0.01, _nonneg)
    tau: float = _f("velocity correlation time of model ou, s", 20.0, _pos)
    x0: tuple = _f(
        "true initial state [px, py, vx, vy], m and m/s",
        (0.0, 0.0, 0.2, 0.1),
        lambda v: None if len(v) == 4 else "expected 4 numbers",
        "floats",
    )
    prior_sigma: tuple = _f(
        "std dev of the initial estimate [px, py, vx, vy]",
        (1.0, 1.0, 0.3, 0.3),
        lambda v: None if len(v) == 4 and min(v) > 0 else "expected 4 numbers > 0",
        "floats",
    )


@dataclass(frozen=True)
class CLSpec:
    enabled: bool = _f("cooperative localization (robot-to-robot measurements)", True)
    sigma_range: float = _f("robot-to-robot range noise, m", 0.05, _pos)
    sigma_bearing: float = _f("robot-to-robot bearing noise, rad", 0.02, _pos)
    landmark_sigma_range: float = _f(
        "landmark range noise, m (0: the robot-to-robot one)", 0.0, _nonneg
    )
    landmark_sigma_bearing: float = _f(
        "landmark bearing noise, rad (0: the robot-to-robot one)", 0.0, _nonneg
    )
    sensing_range: float = _f("robot-to-robot sensing range, m", 50.0, _pos)
    method: str = _f(
        f"CL update method: one of {', '.join(CL_METHODS)}",
        "qr-modified",
        lambda v: None if v in CL_METHODS else f"expected one of {CL_METHODS}",
    )
    gate_prob: float = _f(
        "chi-square gate probability, 0 = no gate",
        0.0,
        lambda v: None if 0 <= v < 1 else "must be in [0, 1)",
    )


@dataclass(frozen=True)
class RingSpec:
    max_sweeps: int = _f("Gauss-Seidel sweeps at most (Algorithm 2)", 4, _pos)
    rtol: float = _f("relative objective change that stops the ring", 0.01, _frac)


@dataclass(frozen=True)
class RobotsSpec:
    count: int = _f("number of robots", 3, lambda v: None if 1 <= v <= 64 else "1..64")
    role: str = _f(
        "role of the robots",
        "tracker",
        lambda v: None if v in ROLES else f"expected one of {ROLES}",
    )
    modalities: tuple = _f(
        "target sensing modality of each robot, cycled: distance, bearing, both",
        ("distance", "bearing", "both"),
        lambda v: (
            None
            if v and all(m in MODALITIES for m in v)
            else f"expected a non-empty list of {MODALITIES}"
        ),
        "strs",
    )
    sigma_d: float = _f("distance noise std, m", 0.3, _pos)
    sigma_theta: float = _f("bearing noise std, rad", 0.05, _pos)
    v_max: float = _f("speed limit, m/s", 1.0, _pos)
    rho: float = _f("closest allowed approach to the target, m", 1.0, _nonneg)
    sensing_range: float = _f("target sensing range, m", 40.0, _pos)
    spawn_radius: float = _f("initial robots on a circle of this radius, m", 6.0, _pos)
    sigma_v: float = _f("odometry velocity noise std, m/s", 0.05, _pos)
    sigma_omega: float = _f("odometry turn-rate noise std, rad/s", 0.03, _pos)
    motion_noise: float = _f("true motion noise relative to the command, m/s", 0.02, _nonneg)
    pose_sigma0: tuple = _f(
        "std dev of the initial pose estimate [x, y, theta]",
        (0.05, 0.05, 0.02),
        lambda v: None if len(v) == 3 and min(v) > 0 else "expected 3 numbers > 0",
        "floats",
    )
    horizon: int = _f("multi-step horizon K (role multistep)", 3, _pos)
    keep_range: float = _f(
        "a tracker (roles tracker, multistep) commands no point farther than this fraction of "
        "sensing_range from the predicted target (at least rho): a farther one is pulled in "
        "radially; 0: no limit (Algorithms 2 and 4 as the dissertation states them)",
        0.5,
        lambda v: None if 0 <= v <= 1 else "must be in [0, 1]",
    )


@dataclass(frozen=True)
class FormationSpec:
    leader_speed: float = _f("leader forward speed, m/s", 0.5, _nonneg)
    leader_turn: float = _f("leader turn rate, rad/s (0: the straight line of Chapter 2)", 0.0)
    distance: float = _f("leader-follower slot distance, m", 3.0, _pos)
    radius_frac: float = _f("deviation radius r as a fraction of ||p0|| (0.1 in Ch. 2)", 0.1, _frac)


def _choice(options):
    return lambda v: None if v in options else f"{v!r}: expected one of {options}"


@dataclass(frozen=True)
class RespawnSpec:
    """What the launcher does when a process of the session fails."""

    fusion: str = _f(
        "the fusion center: never (the session fails) or on-failure (restarted from its last "
        "checkpoint, up to max_restarts times)",
        "on-failure",
        _choice(RESPAWN),
    )
    robots: str = _f(
        "a robot process: never (the session fails) or on-failure (restarted; it rejoins from "
        "the fusion center's latest posterior of it)",
        "never",
        _choice(RESPAWN),
    )
    max_restarts: int = _f("restarts of one process at most (then the session fails)", 3, _nonneg)
    checkpoint: bool = _f(
        "the fusion center writes its checkpoint (its belief) each step, for a restart", True
    )
    recorder: str = _f(
        "the recorder: never (the session fails) or on-failure (restarted, up to max_restarts "
        "times; it writes the next segment, session.1.mcap, session.2.mcap, ...)",
        "on-failure",
        _choice(RESPAWN),
    )


@dataclass(frozen=True)
class Scenario:
    """One session: the team, the target, the CL and ring parameters, the clock."""

    name: str = _f("scenario name", "default")
    description: str = _f("one line on what it shows", "")
    steps: int = _f("number of steps", 100, _pos)
    seed: int = _f("seed of the simulation", 0, _nonneg)
    dt: float = _f("step period (simulated), s", 1.0, _pos)
    odometry_rate: int = _f("odometry ticks per step", 4, _pos)
    rate_hz: float = _f(
        "real-time pacing of the steps, 0 = lockstep as fast as possible", 0.0, _nonneg
    )
    step_timeout: float = _f("deadline of every wait within a step, s", 5.0, _pos)
    startup_timeout: float = _f("deadline for every process to come up, s", 60.0, _pos)
    target: TargetSpec = field(default_factory=TargetSpec, metadata={"doc": "[target]"})
    cl: CLSpec = field(default_factory=CLSpec, metadata={"doc": "[cl]"})
    ring: RingSpec = field(default_factory=RingSpec, metadata={"doc": "[ring]"})
    robots: RobotsSpec = field(default_factory=RobotsSpec, metadata={"doc": "[robots]"})
    formation: FormationSpec = field(default_factory=FormationSpec, metadata={"doc": "[formation]"})
    respawn: RespawnSpec = field(default_factory=RespawnSpec, metadata={"doc": "[respawn]"})
    secure: bool = _f(
        "a secure session (what `activesense run --secure` asks for): TLS on every link, "
        "authenticated processes, access control (default deny)",
        False,
    )
    dataset: str = _f("MR.CLAM dataset folder (robots role replay)", "")
    initial_poses: tuple = _f(
        "known initial poses [[x, y, theta], ...], one per robot (empty: the spawn circle)",
        (),
        lambda v: None if all(len(p) == 3 for p in v) else "expected [x, y, theta] rows",
        "points",
    )
    odometry_calibration: tuple = _f(
        "per robot [scale_v, scale_omega, bias_omega] applied to the recorded commanded "
        "velocities (robots role replay; empty: none): v' = a v, omega' = b omega + c on a "
        "moving piece",
        (),
        lambda v: (
            None
            if all(len(p) == 3 and p[0] > 0 and p[1] > 0 for p in v)
            else "expected [scale_v > 0, scale_omega > 0, bias_omega] rows"
        ),
        "points",
    )
    landmarks: tuple = _f(
        "known landmark positions [[x, y], ...] (the map, for landmark measurements)",
        (),
        lambda v: None if all(len(p) == 2 for p in v) else "expected [x, y] rows",
        "points",
    )

    # -- derived --------------------------------------------------------------------------------
    @property
    def robot_ids(self) -> list[int]:
        return list(range(self.robots.count))

    def modality(self, i: int) -> str:
        return self.robots.modalities[i % len(self.robots.modalities)]

    def with_overrides(self, values: Mapping[str, Any] | None = None, **kw: Any) -> Scenario:
        """A validated copy with changes: top-level keywords (``steps=``, ``seed=``;
        ``robots_count=`` for robots.count) or dotted keys in ``values``
        (``{"cl.sigma_range": 0.1}``). None values are skipped."""
        d = to_dict(self)
        items = dict(values or {})
        items.update({("robots.count" if k == "robots_count" else k): v for k, v in kw.items()})
        for k, v in items.items():
            if v is None:
                continue
            *path, last = k.split(".")
            node = d
            for part in path:
                if part not in node or not isinstance(node[part], dict):
                    raise ScenarioError(k, "unknown key")
                node = node[part]
            node[last] = list(v) if isinstance(v, tuple) else v
        return from_dict(d)


def _coerce(key: str, value: Any, f: dataclasses.Field):
    kind = f.metadata.get("kind")
    typ = f.type if isinstance(f.type, type) else eval(f.type)  # noqa: S307 (our own annotations)
    if kind == "floats":
        if not isinstance(value, (list, tuple)) or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in value
        ):
            raise ScenarioError(key, f"{value!r} is not a list of numbers", value)
        value = tuple(float(x) for x in value)
        if not all(math.isfinite(x) for x in value):
            raise ScenarioError(key, f"{value!r} has non-finite numbers", value)
    elif kind == "points":
        if not isinstance(value, (list, tuple)) or not all(
            isinstance(p, (list, tuple))
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in p)
            for p in value
        ):
            raise ScenarioError(key, "expected a list of rows of numbers", value)
        value = tuple(tuple(float(x) for x in p) for p in value)
        if not all(math.isfinite(x) for p in value for x in p):
            raise ScenarioError(key, "has non-finite numbers", value)
    elif kind == "strs":
        if not isinstance(value, (list, tuple)) or not all(isinstance(x, str) for x in value):
            raise ScenarioError(key, f"{value!r} is not a list of strings", value)
        value = tuple(value)
    elif typ is bool:
        if not isinstance(value, bool):
            raise ScenarioError(key, f"{value!r} is not true/false", value)
    elif typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(key, f"{value!r} is not an integer", value)
    elif typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(key, f"{value!r} is not a number", value)
        value = float(value)
        if not math.isfinite(value):
            raise ScenarioError(key, f"{value!r} is not finite", value)
    elif typ is str:
        if not isinstance(value, str):
            raise ScenarioError(key, f"{value!r} is not a string", value)
    check = f.metadata.get("check")
    if check is not None:
        problem = check(value)
        if problem:
            raise ScenarioError(
                key, f"{value!r} {problem}" if "must" in problem else problem, value
            )
    return value


def _build(cls, d: Any, prefix: str):
    if not isinstance(d, dict):
        raise ScenarioError(prefix.rstrip(".") or "<root>", f"expected a table, got {d!r}", d)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k in d:
        if k not in fields:
            raise ScenarioError(prefix + k, f"unknown key (known: {', '.join(fields)})")
    kw = {}
    for name, f in fields.items():
        if name not in d:
            continue
        typ = f.type if isinstance(f.type, type) else eval(f.type)  # noqa: S307
        if dataclasses.is_dataclass(typ):
            kw[name] = _build(typ, d[name], prefix + name + ".")
        else:
            kw[name] = _coerce(prefix + name, d[name], f)
    return cls(**kw)


def from_dict(d: dict) -> Scenario:
    """A validated :class:`Scenario`; :class:`ScenarioError` names the first bad key."""
    scn = _build(Scenario, d, "")
    if scn.robots.role == "formation" and scn.robots.count < 2:
        raise ScenarioError("robots.count", "a formation needs a leader and a follower (>= 2)")
    if scn.initial_poses and len(scn.initial_poses) != scn.robots.count:
        raise ScenarioError(
            "initial_poses", f"{len(scn.initial_poses)} poses for {scn.robots.count} robots"
        )
    if scn.odometry_calibration and len(scn.odometry_calibration) != scn.robots.count:
        raise ScenarioError(
            "odometry_calibration",
            f"{len(scn.odometry_calibration)} rows for {scn.robots.count} robots",
        )
    if scn.robots.role == "replay" and not scn.dataset:
        raise ScenarioError("dataset", "role replay plays a recorded dataset: give its folder")
    if scn.robots.role == "formation" and not scn.cl.enabled:
        raise ScenarioError(
            "cl.enabled",
            "a formation's followers need their bearings to the "
            "leader (robot-to-robot measurements)",
        )
    if scn.robots.role == "multistep" and set(scn.robots.modalities) != {"distance"}:
        raise ScenarioError("robots.modalities", "role multistep is distance-only (Chapter 4)")
    if scn.robots.role in ("tracker", "multistep") and not scn.target.enabled:
        raise ScenarioError("target.enabled", f"role {scn.robots.role} needs a target")
    return scn


def to_dict(scn) -> dict:
    out = {}
    for f in dataclasses.fields(scn):
        v = getattr(scn, f.name)
        out[f.name] = (
            to_dict(v) if dataclasses.is_dataclass(v) else (list(v) if isinstance(v, tuple) else v)
        )
    return out


#: the package of the scenario files shipped with ActiveSense (package data, NAME.toml)
SCENARIO_PACKAGE = "activesense"


def scenario_dir() -> Traversable:
    """The folder of the shipped scenarios, ``activesense/scenarios`` (package data, read with
    :mod:`importlib.resources`: a checkout, an installed package or a zip alike)."""
    return resources.files(SCENARIO_PACKAGE) / "scenarios"


def available() -> list[str]:
    """The names of the shipped scenarios (``default``, ``tracking``, ...), sorted."""
    return sorted(
        p.name[: -len(".toml")] for p in scenario_dir().iterdir() if p.name.endswith(".toml")
    )


def _field_at(key: str, value=NO_VALUE) -> dataclasses.Field:
    """The field of :class:`Scenario` at a dotted ``key`` (ScenarioError if there is none)."""
    cls: type[Any] | None = Scenario
    f: dataclasses.Field[Any] | None = None
    parts = key.split(".")
    for j, part in enumerate(parts):
        if cls is None:
            raise ScenarioError(key, f"unknown key ({'.'.join(parts[:j])} is not a table)", value)
        fields = {g.name: g for g in dataclasses.fields(cls)}
        if part not in fields:
            where = ".".join(parts[:j]) or "a scenario"
            raise ScenarioError(key, f"unknown key (known in {where}: {', '.join(fields)})", value)
        f = fields[part]
        typ = f.type if isinstance(f.type, type) else eval(f.type)  # noqa: S307 (our own)
        cls = typ if dataclasses.is_dataclass(typ) else None
    if f is None:  # unreachable: str.split gives at least one part
        raise ScenarioError(key, "empty key", value)
    return f


def apply_overrides(d: dict, overrides: Mapping[str, Any]) -> dict:
    """A copy of the scenario table ``d`` (as read from its file, before validation) with the
    dotted keys of ``overrides`` set (``{"robots.count": 6, "ring.rtol": 1e-4}``).

    A key must name a field of :class:`Scenario` (ScenarioError otherwise, naming it); its value
    is validated with the rest by :func:`from_dict`. A whole table may be set
    (``{"ring": {"rtol": 1e-4}}``): it replaces the file's.
    """
    out = json.loads(json.dumps(d)) if d else {}
    for key, value in overrides.items():
        _field_at(key, value)
        *path, last = key.split(".")
        node = out
        for part in path:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ScenarioError(part, f"expected a table, got {nxt!r}", nxt)
            node = nxt
        node[last] = list(value) if isinstance(value, tuple) else value
    return out


def load(name_or_path: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Load a scenario by name (a shipped one, ``activesense/scenarios/NAME.toml``) or path
    (.toml or .json), with the dotted-key ``overrides`` applied before it is validated
    (:func:`apply_overrides`)."""
    p = Path(name_or_path)
    src: Path | Traversable = p
    if not p.suffix:
        src = scenario_dir() / f"{p.name}.toml"
        if not src.is_file():
            raise ScenarioError(
                "<scenario>", f"no scenario {str(name_or_path)!r} (known: {', '.join(available())})"
            )
    elif not p.exists():
        raise ScenarioError("<scenario>", f"no file {str(p)!r}")
    try:
        text = src.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError("<scenario>", f"{src}: cannot read it ({exc})") from None
    try:
        if p.suffix == ".json":
            d = json.loads(text)
        else:
            d = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ScenarioError("<scenario>", f"{src}: {exc}") from None
    if overrides:
        if not isinstance(d, dict):
            raise ScenarioError("<root>", f"expected a table, got {d!r}", d)
        d = apply_overrides(d, overrides)
    return from_dict(d)


def save_json(scn: Scenario, path: Path) -> Path:
    path.write_text(json.dumps(to_dict(scn), indent=2) + "\n")
    return path
