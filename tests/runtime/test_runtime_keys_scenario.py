"""Keys and scenario loading/validation."""

import dataclasses
import json
import math

import pytest

from activesense.runtime import keys
from activesense.runtime import scenario as sc


def test_keys_round_trip():
    k = keys.data("abc", "robot", 3, "proposal")
    assert k == "activesense/abc/robot/3/proposal"
    assert keys.parse(k) == ("abc", "robot", "3", "proposal")
    a = keys.alive("abc", "robot", 3)
    sid, role, ident, inst = keys.parse_alive(a)
    assert (sid, role, ident) == ("abc", "robot", "3") and inst
    assert keys.alive("abc", "robot", 3) != a  # a fresh instance id: restarts are visible


@pytest.mark.parametrize(
    "bad",
    [
        ("a/b", "robot", 1, "x"),
        ("a", "nobody", 1, "x"),
        ("a", "robot", "*", "x"),
        ("a", "robot", 1, ""),
    ],
)
def test_keys_refuse_bad_chunks(bad):
    with pytest.raises(ValueError):
        keys.data(*bad)


def test_every_shipped_scenario_loads():
    names = sc.available()
    for required in ("default", "tracking", "formation", "multistep", "cl"):
        assert required in names
    for n in names:
        scn = sc.load(n)
        assert scn.steps > 0 and scn.robots.count >= 1


def test_default_is_three_trackers_one_of_each_modality_with_cl():
    scn = sc.load("default")
    assert scn.robots.count == 3 and scn.robots.role == "tracker" and scn.cl.enabled
    assert sorted(scn.modality(i) for i in scn.robot_ids) == ["bearing", "both", "distance"]
    assert scn.steps == 100


@pytest.mark.parametrize(
    "d, key",
    [
        ({"stepz": 3}, "stepz"),
        ({"steps": 0}, "steps"),
        ({"steps": "many"}, "steps"),
        ({"dt": -1.0}, "dt"),
        ({"robots": {"count": 0}}, "robots.count"),
        ({"robots": {"colour": 1}}, "robots.colour"),
        ({"robots": {"modalities": ["sonar"]}}, "robots.modalities"),
        ({"ring": {"rtol": 2.0}}, "ring.rtol"),
        ({"target": {"x0": [1, 2]}}, "target.x0"),
        ({"cl": {"enabled": "yes"}}, "cl.enabled"),
        ({"cl": 3}, "cl"),
    ],
)
def test_bad_keys_are_named(d, key):
    with pytest.raises(sc.ScenarioError) as err:
        sc.from_dict(d)
    assert err.value.key == key and f"'{key}'" in str(err.value)


def test_json_round_trip_and_overrides(tmp_path):
    scn = sc.load("default").with_overrides(steps=7, robots_count=5, seed=9)
    p = sc.save_json(scn, tmp_path / "s.json")
    back = sc.load(p)
    assert back == scn and back.steps == 7 and back.robots.count == 5
    assert json.loads(p.read_text())["robots"]["count"] == 5


def test_toml_file_path(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text('name = "mine"\nsteps = 3\n[robots]\ncount = 2\n')
    assert sc.load(p).robots.count == 2
    p.write_text("steps = [\n")
    with pytest.raises(sc.ScenarioError):
        sc.load(p)


# --------------------------------------------------------------------------------------------
# Systematic validation: every field of every table, unknown keys at every level, files
# --------------------------------------------------------------------------------------------


def _tables(cls=sc.Scenario, prefix=""):
    """(dotted prefix, dataclass) of the scenario and each of its tables."""
    out = [(prefix, cls)]
    for f in dataclasses.fields(cls):
        typ = eval(f.type, vars(sc)) if isinstance(f.type, str) else f.type
        if dataclasses.is_dataclass(typ):
            out += _tables(typ, prefix + f.name + ".")
    return out


def _leaves():
    """(dotted key, field) of every non-table field."""
    out = []
    for prefix, cls in _tables():
        for f in dataclasses.fields(cls):
            typ = eval(f.type, vars(sc)) if isinstance(f.type, str) else f.type
            if not dataclasses.is_dataclass(typ):
                out.append((prefix + f.name, f))
    return out


LEAVES = dict(_leaves())
TABLES = [p.rstrip(".") for p, _ in _tables() if p]

#: values of the wrong type, by the field's type (or kind of list)
WRONG_TYPE = {
    "bool": ["yes", 1, 0.0, [True]],
    "int": [1.5, "3", True, [3]],
    "float": ["x", True, [1.0], {"a": 1}],
    "str": [5, True, ["a"], 1.5],
    "floats": ["abc", [1, "a"], [True, 1.0], 3.0],
    "strs": [[1], "distance", [True]],
    "points": [[[1, "a"]], [1, 2], "x", [[True, 1, 2]]],
}


def _kind(f) -> str:
    return f.metadata.get("kind") or (f.type if isinstance(f.type, str) else f.type.__name__)


#: out-of-range values of every field that has a range (the others: NO_RANGE)
OUT_OF_RANGE = {
    "steps": [0, -3],
    "seed": [-1],
    "dt": [0.0, -0.5],
    "odometry_rate": [0, -2],
    "rate_hz": [-1.0],
    "step_timeout": [0.0, -1.0],
    "startup_timeout": [0.0, -5.0],
    "initial_poses": [[[1.0, 2.0]], [[0.0, 0.0, 0.0, 1.0]]],
    "landmarks": [[[1.0, 2.0, 3.0]], [[1.0]]],
    "odometry_calibration": [[[1.0, 1.0]], [[0.0, 1.0, 0.0]], [[1.0, -1.0, 0.0]]],
    "target.model": ["ca", ""],
    "target.q": [-0.01],
    "target.tau": [0.0, -20.0],
    "target.x0": [[1.0, 2.0], [0.0] * 5],
    "target.prior_sigma": [[1.0, 1.0, 0.3, 0.0], [1.0, 1.0, -0.3, 0.3], [1.0]],
    "cl.sigma_range": [0.0, -0.05],
    "cl.sigma_bearing": [0.0, -1.0],
    "cl.landmark_sigma_range": [-0.05, math.inf],
    "cl.landmark_sigma_bearing": [-1.0, math.nan],
    "cl.sensing_range": [0.0, -50.0],
    "cl.method": ["qr", "", "QR-MODIFIED"],
    "cl.gate_prob": [1.0, -0.1, 1.5],
    "ring.max_sweeps": [0, -4],
    "ring.rtol": [0.0, 1.0, -0.01, 2.0],
    "robots.count": [0, 65, -1],
    "robots.role": ["leader", ""],
    "robots.modalities": [[], ["sonar"], ["distance", "lidar"]],
    "robots.sigma_d": [0.0, -0.3],
    "robots.sigma_theta": [0.0, -0.05],
    "robots.v_max": [0.0, -1.0],
    "robots.rho": [-1.0],
    "robots.sensing_range": [0.0, -40.0],
    "robots.spawn_radius": [0.0, -6.0],
    "robots.sigma_v": [0.0, -0.05],
    "robots.sigma_omega": [0.0, -0.03],
    "robots.motion_noise": [-0.02],
    "robots.pose_sigma0": [[0.05, 0.05], [0.05, 0.05, 0.0], [0.05, -0.05, 0.02]],
    "robots.horizon": [0, -3],
    "robots.keep_range": [-0.1, 1.5],
    "formation.leader_speed": [-0.5],
    "formation.distance": [0.0, -3.0],
    "formation.radius_frac": [0.0, 1.0, 1.5],
    "respawn.fusion": ["always", "", "on_failure"],
    "respawn.robots": ["always", "Never"],
    "respawn.recorder": ["always", "", "restart"],
    "respawn.max_restarts": [-1],
}

#: fields with no range (any value of the right type); floats among them still must be finite
NO_RANGE = {
    "name",
    "description",
    "dataset",
    "secure",
    "target.enabled",
    "cl.enabled",
    "formation.leader_turn",
    "respawn.checkpoint",
}


def test_every_field_is_classified():
    assert set(OUT_OF_RANGE) | NO_RANGE == set(LEAVES)
    assert not set(OUT_OF_RANGE) & NO_RANGE
    ranged = {k for k, f in LEAVES.items() if f.metadata.get("check") is not None}
    assert ranged == set(OUT_OF_RANGE), sorted(ranged ^ set(OUT_OF_RANGE))


def _nest(key: str, value) -> dict:
    *path, last = key.split(".")
    d = {last: value}
    for p in reversed(path):
        d = {p: d}
    return d


def _bad_cases():
    cases = []
    for key, f in LEAVES.items():
        for v in WRONG_TYPE[_kind(f)]:
            cases.append((key, v, "type"))
        if _kind(f) == "float":
            cases += [(key, float("nan"), "finite"), (key, float("inf"), "finite")]
        for v in OUT_OF_RANGE.get(key, []):
            cases.append((key, v, "range"))
    for t in ["", *TABLES]:
        prefix = t + "." if t else ""
        cases.append((prefix + "bogus", 1, "unknown"))
        cases.append((prefix + "nested_bogus", {"a": 1}, "unknown"))
    for t in TABLES:
        cases += [(t, 3, "table"), (t, "x", "table"), (t, [1], "table")]
    return cases


BAD = _bad_cases()


@pytest.mark.parametrize("key, value, what", BAD, ids=[f"{k}={v!r}" for k, v, _ in BAD])
def test_every_bad_value_is_named(key, value, what):
    with pytest.raises(sc.ScenarioError) as err:
        sc.from_dict(_nest(key, value))
    assert err.value.key == key and f"'{key}'" in str(err.value)


def test_a_bad_key_inside_a_good_table_is_named():
    with pytest.raises(sc.ScenarioError) as err:
        sc.from_dict({"robots": {"count": 3, "extra": {"a": 1}}, "steps": 4})
    assert err.value.key == "robots.extra"


@pytest.mark.parametrize(
    "d, key",
    [
        ({"robots": {"role": "formation", "count": 1}}, "robots.count"),
        ({"initial_poses": [[0, 0, 0]], "robots": {"count": 2}}, "initial_poses"),
        ({"odometry_calibration": [[1, 1, 0]], "robots": {"count": 2}}, "odometry_calibration"),
        ({"robots": {"role": "replay"}}, "dataset"),
        ({"robots": {"role": "formation"}, "cl": {"enabled": False}}, "cl.enabled"),
        ({"robots": {"role": "multistep"}}, "robots.modalities"),
        ({"target": {"enabled": False}}, "target.enabled"),
    ],
)
def test_cross_field_checks_are_named(d, key):
    with pytest.raises(sc.ScenarioError) as err:
        sc.from_dict(d)
    assert err.value.key == key


def test_new_fields_defaults_and_values():
    scn = sc.from_dict({})
    assert scn.secure is False
    assert scn.respawn == sc.RespawnSpec("on-failure", "never", 3, True, "on-failure")
    scn = sc.from_dict(
        {
            "secure": True,
            "respawn": {
                "fusion": "never",
                "robots": "on-failure",
                "max_restarts": 0,
                "checkpoint": False,
                "recorder": "never",
            },
        }
    )
    assert scn.secure and scn.respawn == sc.RespawnSpec("never", "on-failure", 0, False, "never")
    assert sc.from_dict(sc.to_dict(scn)) == scn


def test_cl_methods_are_the_libraries():
    from activesense.cl import METHODS

    assert set(sc.CL_METHODS) == set(METHODS)


def test_file_level_problems(tmp_path):
    cases = {
        "missing.toml": None,
        "syntax.toml": "steps = [\n",
        "dup.toml": "steps = 3\nsteps = 4\n",
        "binary.toml": b"\xff\xfe\x00steps",
        "syntax.json": "{steps: 3",
    }
    for name, text in cases.items():
        p = tmp_path / name
        if isinstance(text, bytes):
            p.write_bytes(text)
        elif text is not None:
            p.write_text(text)
        with pytest.raises(sc.ScenarioError) as err:
            sc.load(p)
        assert err.value.key == "<scenario>" and name in str(err.value)
    (tmp_path / "adir.toml").mkdir()
    with pytest.raises(sc.ScenarioError):
        sc.load(tmp_path / "adir.toml")
    with pytest.raises(sc.ScenarioError, match="known: "):
        sc.load("no-such-scenario")


# --------------------------------------------------------------------------------------------
# `activesense run`: exit 2 naming the field, nothing spawned, no output folder
# --------------------------------------------------------------------------------------------


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == float("inf") else repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def toml_dumps(d: dict) -> str:
    """TOML of a scenario dict (top-level keys, then one table each)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


@pytest.fixture
def no_spawn(monkeypatch):
    """`activesense run` in this process, with spawning made impossible."""
    import subprocess

    from activesense.launch_scripts import launcher

    def refuse(*a, **k):
        raise AssertionError(f"spawned {a!r}")

    monkeypatch.setattr(subprocess, "Popen", refuse)
    monkeypatch.setattr(launcher, "Child", refuse)
    monkeypatch.setattr(launcher, "run_distributed", refuse)
    from activesense.launch_scripts import cli

    return cli.main


def test_run_stops_with_exit_2_on_every_bad_field(tmp_path, no_spawn, capsys):
    n = 0
    for key, value, _ in BAD:
        d = _nest(key, value)  # a sub-table of a table is written inline
        path = tmp_path / f"case{n}.toml"
        path.write_text(toml_dumps(d))
        out = tmp_path / f"out{n}"
        rc = no_spawn(["run", str(path), "--out", str(out), "--quiet"])
        err = capsys.readouterr().err
        assert rc == 2, (key, value, err)
        assert f"'{key}'" in err, (key, value, err)
        assert not out.exists()
        n += 1
    assert n == len(BAD) > 300


def test_run_stops_with_exit_2_on_file_problems(tmp_path, no_spawn, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("steps = [\n")
    for target in (tmp_path / "missing.toml", bad, "no-such-scenario"):
        out = tmp_path / "out"
        assert no_spawn(["run", str(target), "--out", str(out)]) == 2
        assert "scenario key '<scenario>'" in capsys.readouterr().err
        assert not out.exists()


def test_run_as_a_command_exits_2_before_any_process(tmp_path):
    """The real command: exit 2 naming the key, no output folder (so no logs/), no child."""
    import subprocess
    import sys
    import time
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    cases = {
        "robots.count": {"robots": {"count": 0}},
        "respawn.max_restarts": {"respawn": {"max_restarts": -1}},
        "secure": {"secure": "yes"},
        "cl.bogus": {"cl": {"bogus": 1}},
    }
    for key, d in cases.items():
        path = tmp_path / f"{key}.toml"
        path.write_text(toml_dumps(d))
        out = tmp_path / f"out-{key}"
        t0 = time.monotonic()
        r = subprocess.run(
            [
                sys.executable,
                "-P",
                "-m",
                "activesense.launch_scripts.cli",
                "run",
                str(path),
                "--out",
                str(out),
            ],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=root,
        )
        assert r.returncode == 2, r.stderr
        assert f"scenario key '{key}'" in r.stderr
        assert not out.exists()
        assert time.monotonic() - t0 < 60
