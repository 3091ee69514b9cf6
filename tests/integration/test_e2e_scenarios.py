"""Every shipped scenario runs end to end as real processes; its MCAP is read back and checked
(every channel, one message per robot per step where expected, schemas valid)."""

import json

import numpy as np
import pytest
from sessiontools import check_mcap, run_cli

from activesense.runtime import scenario as sc

STEPS = 6


@pytest.mark.parametrize("name", ["tracking", "formation", "multistep", "cl"])
def test_scenario_end_to_end(name, tmp_path):
    out = tmp_path / name
    r = run_cli("run", name, "--steps", STEPS, "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr[-3000:]
    scn = sc.load(out / "scenario.json")
    t = check_mcap(out / "session.mcap", scn)
    s = json.loads((out / "summary.json").read_text())
    assert s["steps"] == STEPS
    assert all(np.isfinite(v) for v in s["cl_rmse"].values())
    assert all(v["rejected"] == 0 and v["timeouts"] == 0 for v in s["messages"].values())
    if name == "formation":
        followers = [i for i in scn.robot_ids if i]
        for i in followers:
            assert all(len(t["relative_pose"][(f"robot/{i}", k)]) == 1 for k in range(STEPS))
        assert set(s["follower_rel_rmse"]) == {str(i) for i in followers}
    if scn.target.enabled:
        assert np.isfinite(s["target_rmse"])


def test_default_with_more_robots_and_a_toml_path(tmp_path):
    p = tmp_path / "two.toml"
    p.write_text('name = "two"\nsteps = 5\n[robots]\ncount = 2\nmodalities = ["both"]\n')
    out = tmp_path / "o"
    # in-process: the overrides go through the same resolution; the processes are tested above
    r = run_cli("run", p, "--robots", 4, "--seed", 3, "--out", out, "--quiet", "--inprocess")
    assert r.returncode == 0, r.stderr[-3000:]
    scn = sc.load(out / "scenario.json")
    assert scn.robots.count == 4 and scn.seed == 3
    check_mcap(out / "session.mcap", scn, recorder=False)
