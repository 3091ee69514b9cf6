"""Keys and scenario loading/validation."""

import json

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
