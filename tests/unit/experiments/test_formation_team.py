"""Chapter 2 with several followers, reduced: per-follower ordering of Figure 2.4, each follower
in its own disk, followers independent of one another, the turning leader, the command's files."""

import csv
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from activesense.experiments.formation import FormationConfig, leader_poses
from activesense.experiments.formation_team import TeamConfig, run, team_slots, team_summary
from activesense.launch_scripts.cli import main as cli_main


@pytest.fixture(scope="module")
def small():
    base = FormationConfig(trials=3, steps=40, gbs_cells=30, seed=1)
    return run(TeamConfig(base=base, followers=3, layout="v"))


def test_slots_of_the_two_layouts():
    line = team_slots("line", 3, math.sqrt(5.0))
    # follower 1 at the dissertation's p0 = [-1, 2] (Section 2.5), then 2 p0, 3 p0
    np.testing.assert_allclose(line, [[-1.0, 2.0], [-2.0, 4.0], [-3.0, 6.0]], rtol=0, atol=1e-15)
    v = team_slots("v", 4, 3.0)
    # the first row: mirror images, both at the slot distance behind the leader
    np.testing.assert_allclose(np.hypot(*v[:2].T), [3.0, 3.0], rtol=1e-12)
    np.testing.assert_allclose(v[0], v[1] * [1.0, -1.0], rtol=1e-12)
    assert np.all(v[:, 0] < 0.0)  # behind the leader
    assert v[2, 0] < v[0, 0]  # the second row further back


def test_bad_config_names_the_value():
    with pytest.raises(ValueError, match="layout"):
        TeamConfig(layout="circle")
    with pytest.raises(ValueError, match="followers"):
        TeamConfig(followers=0)
    with pytest.raises(ValueError, match="distance"):
        TeamConfig(distance=-1.0)
    with pytest.raises(ValueError, match="omega_leader"):
        FormationConfig(omega_leader=float("nan"))


def test_every_follower_ram_as_good_as_gbs_and_better_than_the_rest(small):
    for j, fr in enumerate(small.followers):
        mean = fr.mean_trace()
        m = {s: v[1:].mean() for s, v in mean.items()}
        # RAM is the global optimum of each step (GBS a grid): over the run, not worse than
        # GBS beyond the spread of 3 trials (the one-follower test allows 15 % at the end)
        assert m["RAM"] <= 1.10 * m["GBS"], (j, m)
        assert m["RAM"] < min(m["MME"], m["CRM"]), (j, m)
        # MTF is unobservable along the line of sight: at the end it is far above RAM (the
        # one-follower test's bound, at the final step)
        assert mean["RAM"][-1] < mean["MTF"][-1] / 3, (j, mean["RAM"][-1], mean["MTF"][-1])


def test_each_follower_stays_in_its_own_disk(small):
    for j, fr in enumerate(small.followers):
        fc = small.config.follower_config(j)
        for s, pts in fr.chosen.items():
            dist = np.hypot(*(pts - np.asarray(fc.p0)).T)
            assert dist.max() <= fc.r * (1 + 1e-9), (j, s)
        ram_dist = np.hypot(*(fr.chosen["RAM"] - np.asarray(fc.p0)).T)
        assert np.mean(np.isclose(ram_dist, fc.r, rtol=1e-6)) > 0.8, j  # rides the circle
    summ = team_summary(small)
    assert set(summ["followers"]) == {"F1", "F2", "F3"}
    # the V's disks are far apart: the followers never come near each other nor the leader
    for s, t in summ["team"].items():
        assert t["min_follower_separation_m"] > 0.5, s
        assert t["min_leader_distance_m"] > 0.5, s


def test_followers_are_independent_of_one_another(small):
    """Follower j's draws and results do not depend on how many followers there are, and
    no two followers share draws (with the same draws, their true initial poses would be
    drawn at the same offset from their slots)."""
    two = run(replace(small.config, followers=2))
    for j in range(2):
        for s in small.config.base.strategies:
            np.testing.assert_array_equal(two.followers[j].trace[s], small.followers[j].trace[s])
    offsets = [
        fr.truth["RAM"][0] - [*small.config.follower_config(j).p0, 0.0]
        for j, fr in enumerate(small.followers)
    ]
    for j in range(len(offsets)):
        for k in range(j):
            assert np.min(np.abs(offsets[j] - offsets[k])) > 1e-9, (j, k)


def test_leader_arc_against_integration_and_rigid_formation_when_turning():
    base = FormationConfig(
        trials=1, steps=60, omega_leader=0.3, sigma_v=0.0, sigma_w=0.0,
        P_init=(1e-14, 1e-14, 1e-14), strategies=("MTF",),
    )  # fmt: skip
    # the closed-form arc against a fine Euler integration of the unicycle
    L = leader_poses(base)
    sub = 200
    x = np.zeros(3)
    h = base.dt / sub
    for k in range(base.steps):
        for _ in range(sub):
            x = x + h * np.array([base.v_leader * np.cos(x[2]), base.v_leader * np.sin(x[2]), 0.3])
        np.testing.assert_allclose(L[k + 1], x, atol=2e-4)
    # without noise MTF holds its slot through the turn: in the global frame every follower
    # keeps its distance to the leader and to the others (a rigid formation)
    res = run(TeamConfig(base=base, followers=3, layout="line"))
    pos = [res.to_global(fr.truth["MTF"][:, :2]) for fr in res.followers]
    for j, p in enumerate(pos):
        d0 = math.hypot(*res.config.follower_config(j).p0)
        np.testing.assert_allclose(np.hypot(*(p - res.leader[:, :2]).T), d0, rtol=1e-5)
    gap = np.hypot(*(pos[0] - pos[2]).T)
    np.testing.assert_allclose(gap, gap[0], rtol=1e-5)
    # and the leader has turned: 0.3 rad/s for 3 s
    assert res.leader[-1, 2] == pytest.approx(0.9)


def test_command_writes_csv_png_json(tmp_path):
    out = tmp_path / "formation-team"
    rc = cli_main(
        ["experiment", "formation-team", "--followers", "3", "--trials", "2", "--steps", "10",
         "--gbs-cells", "12", "--out", str(out), "--quiet"]
    )  # fmt: skip
    assert rc == 0
    with open(out / "mean_trace.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0][:3] == ["time_s", "F1_RAM", "F1_GBS"]
    assert len(rows[0]) == 1 + 3 * 5
    assert len(rows) == 12
    with open(out / "trajectories.csv") as f:
        traj = list(csv.DictReader(f))
    assert len(traj) == 5 * 3 * 11
    assert {r["follower"] for r in traj} == {"1", "2", "3"}
    summ = json.loads((out / "summary.json").read_text())
    assert summ["config"]["followers"] == 3 and summ["config"]["trials"] == 2
    assert len(summ["config"]["slots"]) == 3
    for name in ("fig_team_trajectories.png", "fig_team_mean_trace.png"):
        assert (out / name).stat().st_size > 1000
