"""Tracking that lasts (issue 16): the sessions' bounded-speed target, the range a tracker keeps
to it, and what a session says when the target leaves every robot's sensing range.

The long sessions run ``activesense run --inprocess``'s loop (:func:`activesense.runtime.
inprocess.run`, the twin every distributed session equals to 1e-9) for 2,000 steps of each
shipped tracking scenario, and of the formation, and read back what it recorded.
"""

from __future__ import annotations

import json
import logging
import sys
import time

import numpy as np
import pytest

from activesense.estimation import planar
from activesense.estimation.angles import wrap_angle
from activesense.estimation.metrics import to_local
from activesense.roles import sim
from activesense.roles.params import SimParams, TargetModel
from activesense.roles.strategies import keep_distance, keep_within, strategy_for
from activesense.runtime import inprocess
from activesense.runtime import scenario as sc
from activesense.runtime.summary import by_type, read, summarize

#: the shipped scenarios with a target (formation, cl and mrclam have none)
TRACKING = ("default", "tracking", "multistep")


def test_the_shipped_tracking_scenarios_are_these():
    with_target = {n for n in sc.available() if n != "mrclam" and sc.load(n).target.enabled}
    assert with_target == set(TRACKING)


@pytest.mark.parametrize("name", TRACKING)
def test_shipped_targets_are_ou_well_below_v_max(name):
    """The sim's and the fusion center's model is the scenario's OU model, its stationary
    speed far below the robots' limit: sigma_v = sqrt(q tau / 2) <= v_max / 3 (a speed above
    v_max has probability exp(-v_max^2 / (2 sigma_v^2)) <= exp(-4.5) = 1%)."""
    from activesense.estimation.target import ou_model, ou_speed_sigma
    from activesense.roles.params import FusionParams

    scn = sc.load(name)
    t = scn.target
    assert t.model == "ou"
    assert ou_speed_sigma(t.q, t.tau) <= scn.robots.v_max / 3
    Phi, Q = ou_model(scn.dt, t.q, t.tau)
    for model in (SimParams.from_scenario(scn).target, FusionParams.from_scenario(scn).target):
        np.testing.assert_array_equal(model.Phi, Phi)
        np.testing.assert_array_equal(model.Q, Q)


def test_target_model_of_names_its_problems():
    with pytest.raises(ValueError, match="tau"):
        TargetModel.of("ou", 0.5, 0.01)
    with pytest.raises(ValueError, match="'ca'"):
        TargetModel.of("ca", 0.5, 0.01)
    cv = TargetModel.of_scenario(sc.load("default", {"target.model": "cv"}))
    np.testing.assert_array_equal(cv.Phi[:2, 2:], 0.5 * np.eye(2))  # dt I: constant velocity


# -- keep_range --------------------------------------------------------------------------------


def test_keep_within_pulls_in_radially_only_beyond_the_radius():
    np.testing.assert_array_equal(keep_within([3.0, 4.0], 10.0), [3.0, 4.0])
    np.testing.assert_allclose(keep_within([30.0, 40.0], 10.0), [6.0, 8.0], rtol=1e-15)
    np.testing.assert_array_equal(keep_within([30.0, 40.0], float("inf")), [30.0, 40.0])


def test_keep_distance_of_the_scenarios():
    scn = sc.load("default")
    assert keep_distance(scn) == scn.robots.keep_range * scn.robots.sensing_range
    assert keep_distance(scn.with_overrides({"robots.keep_range": 0.0})) == float("inf")
    tiny = scn.with_overrides({"robots.sensing_range": 1.0})  # 0.25 m < rho: rho wins
    assert keep_distance(tiny) == scn.robots.rho
    assert strategy_for(scn).keep == keep_distance(scn)
    assert strategy_for(sc.load("multistep")).keep == keep_distance(sc.load("multistep"))


# -- the target out of range: the rule, the log line, the summary -----------------------------


def test_in_range_is_the_rule_of_sense():
    """target_in_range says what sense() does: some robot measures the target."""
    scn = sc.load("default", {"robots.sensing_range": 6.0})
    sp = SimParams.from_scenario(scn)
    rng = np.random.default_rng(4)
    seen = set()
    for _ in range(200):
        odo = tuple((np.zeros(0),) * 3 for _ in range(3))
        target = np.r_[rng.uniform(-3, 3, 2), 0.0, 0.0]
        w = sim.World(0, rng.uniform(-8, 8, (3, 3)), target, odo)
        measured = any(s.target.size for s in sim.sense(sp, w, np.random.default_rng(0)))
        assert sim.target_in_range(sp, w) == measured
        seen.add(measured)
    assert seen == {True, False}
    assert sim.target_in_range(sp, sim.World(0, np.zeros((3, 3)), np.zeros(0))) is None


def test_watch_range_warns_once_per_run_and_counts():
    sp = SimParams.from_scenario(sc.load("default"))  # sensing range 40 m
    poses = np.zeros((3, 3))
    far = [0, 0, 1, 1, 1, 0, 1, 0, 0, 1, 1]  # 1: the target 50 m away
    w = sim.RangeWatch()
    notes = []
    for k, f in enumerate(far):
        world = sim.World(k, poses, np.array([50.0 if f else 5.0, 0.0, 0.0, 0.0]))
        w, note = sim.watch_range(sp, world, w)
        notes.append(note)
    warned = [k for k, n in enumerate(notes) if n and n[0] == logging.WARNING]
    back = [k for k, n in enumerate(notes) if n and n[0] == logging.INFO]
    assert warned == [2, 6, 9] and back == [5, 7]
    assert "target out of range" in notes[2][1] and "50.0 m" in notes[2][1]
    assert (w.steps, w.first_step, w.longest_run, w.run) == (6, 2, 3, 2)


def _truth_out(folder, sensing_range, steps):
    """Steps whose recorded truth has the target beyond every robot, computed here."""
    t = by_type(read(folder / "session.mcap", types=("truth",), viz=False)["wire"])
    out = []
    for (_, k), es in t["truth"].items():
        tr = es[0].msg
        d = np.linalg.norm(tr.poses[:, :2] - tr.target[:2], axis=1)
        if k < steps and not np.any(d <= sensing_range):
            out.append(k)
    return sorted(out)


def _runs(ks):
    longest = run = 0
    for a, b in zip([None, *ks], ks, strict=False):
        run = run + 1 if a is not None and b == a + 1 else 1
        longest = max(longest, run)
    return longest


def test_out_of_range_inprocess_is_logged_and_in_the_summary(tmp_path, caplog):
    from activesense.launch_scripts.launcher import SessionOptions, run_session

    opts = SessionOptions(
        steps=40, inprocess=True, quiet=True, out=tmp_path / "s",
        overrides={"robots.sensing_range": 3.0, "robots.spawn_radius": 2.0},
    )  # fmt: skip
    with caplog.at_level(logging.INFO, logger="activesense.sim"):
        s = run_session("default", opts)
    assert s.exit == 0
    oor = json.loads((tmp_path / "s" / "summary.json").read_text())["target_out_of_range"]
    ks = _truth_out(tmp_path / "s", 3.0, 40)
    assert ks and oor == {"steps": len(ks), "first_step": ks[0], "longest_run": _runs(ks)}
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert warnings and f"step {ks[0]}: target out of range" in warnings[0].getMessage()
    assert len(warnings) == sum(1 for a, b in zip([None, *ks], ks, strict=False) if a != b - 1)


def test_in_range_session_says_zero(tmp_path):
    from activesense.launch_scripts.launcher import SessionOptions, run_session

    s = run_session("default", SessionOptions(steps=5, inprocess=True, quiet=True,
                                              out=tmp_path / "s"))  # fmt: skip
    assert s.data["target_out_of_range"] == {"steps": 0, "first_step": None, "longest_run": 0}
    cl = run_session("cl", SessionOptions(steps=3, inprocess=True, quiet=True, out=tmp_path / "c"))
    assert "target_out_of_range" not in cl.data


@pytest.mark.slow
def test_out_of_range_distributed_is_logged_by_the_sim(tmp_path):
    """The distributed session: the sim process logs it (logs/sim-0.log), the summary has it,
    equal to its in-process twin's."""
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parents[1] / "integration"))
    from sessiontools import run_cli

    args = ("--steps", 30, "--seed", 5, "--set", "robots.sensing_range=3.0", "--quiet")
    r = run_cli("run", "default", *args, "--out", tmp_path / "d")
    assert r.returncode == 0, r.stderr[-3000:]
    r2 = run_cli("run", "default", *args, "--out", tmp_path / "i", "--inprocess")
    assert r2.returncode == 0, r2.stderr[-3000:]
    oor = [json.loads((tmp_path / d / "summary.json").read_text())["target_out_of_range"]
           for d in ("d", "i")]  # fmt: skip
    assert oor[0] == oor[1] and oor[0]["steps"] > 0
    log = "".join(p.read_text() for p in (tmp_path / "d" / "logs").glob("sim*"))
    assert f"step {oor[0]['first_step']}: target out of range" in log and "WARNING" in log


# -- 2,000-step sessions -----------------------------------------------------------------------

LONG = 2000
TAIL = 500


def _long_session(name, tmp_path, seed=None):
    scn = sc.load(name).with_overrides(steps=LONG, seed=seed)
    t0 = time.perf_counter()
    inprocess.run(scn, tmp_path)
    wall = time.perf_counter() - t0
    t = by_type(
        read(tmp_path / "session.mcap", types=("truth", "target_belief"), viz=False)["wire"]
    )
    truth = {k: es[0].msg for (_, k), es in t["truth"].items()}
    bel = {k: es[0].msg for (_, k), es in t["target_belief"].items()}
    ks = range(LONG - TAIL, LONG)
    err = np.array([np.linalg.norm(bel[k].x_post[:2] - truth[k].target[:2]) for k in ks])
    sq = np.array([np.sqrt(np.trace(bel[k].P_post[:2, :2])) for k in ks])
    return scn, err, sq, summarize(tmp_path / "session.mcap"), wall


@pytest.mark.slow
@pytest.mark.parametrize("name", TRACKING)
def test_a_2000_step_session_keeps_its_target(name, tmp_path):
    """2,000 steps (1,000 s): the target never leaves every robot's sensing range, and over the
    last 500 steps its position error stays below sensing_range - keep_distance, the error at
    which a robot the strategy keeps at keep_distance from the estimate could lose the
    target (a fixed figure of the scenario, 30 m for the shipped ones; the CV target of
    the issue passed it by step 300)."""
    scn, err, sq, summ, wall = _long_session(name, tmp_path)
    print("\n" + _figures(scn, err, sq, summ, wall))
    assert summ["target_out_of_range"]["steps"] == 0
    assert err.max() < scn.robots.sensing_range - keep_distance(scn)


def _figures(scn, err, sq, summ, wall) -> str:
    return (
        f"{scn.name} seed {scn.seed}: last {TAIL} of {LONG} steps: target error mean "
        f"{err.mean():.2f} m, max {err.max():.2f} m; mean sqrt(trace P_pos) {sq.mean():.2f} m; "
        f"out of range {summ['target_out_of_range']}; {wall:.1f} s"
    )


# -- a 2,000-step formation -------------------------------------------------------------------


def _long_formation(tmp_path, seed=None):
    """Per follower over the last TAIL steps: its relative-position error (the estimate of its
    relative_pose message against the truth in the leader's frame), its NEES, its true
    distance to its slot; computed here from the log."""
    scn = sc.load("formation").with_overrides(steps=LONG, seed=seed)
    t0 = time.perf_counter()
    inprocess.run(scn, tmp_path)
    wall = time.perf_counter() - t0
    t = by_type(
        read(tmp_path / "session.mcap", types=("truth", "relative_pose"), viz=False)["wire"]
    )
    truth = {k: es[0].msg.poses for (_, k), es in t["truth"].items()}
    out = {}
    for i in range(1, scn.robots.count):
        p0 = planar.formation_slot(i, scn.formation.distance)
        err, nees, slot = [], [], []
        for k in range(LONG - TAIL, LONG):
            f = t["relative_pose"][(f"robot/{i}", k)][0].msg
            L, F = truth[k][0], truth[k][i]
            p = to_local(L, F[:2])
            e = np.r_[p - f.x[:2], wrap_angle(F[2] - L[2] - f.x[2])]
            err.append(np.hypot(*e[:2]))
            nees.append(float(e @ np.linalg.solve(f.P, e)))
            slot.append(np.hypot(*(p - p0)))
        out[i] = (np.array(err), np.array(nees), np.array(slot))
    return scn, out, wall


def _formation_bounds(scn, i):
    """Follower i's (relative-position error bound, slot-distance bound), m: sqrt(2) d^2
    sigma_beta / (2 r) and 2 r, d = ||p0|| its slot distance, r its deviation radius."""
    d = float(np.hypot(*planar.formation_slot(i, scn.formation.distance)))
    r = scn.formation.radius_frac * d
    return np.sqrt(2.0) * d**2 * scn.cl.sigma_bearing / (2.0 * r), 2.0 * r


@pytest.mark.slow
def test_a_2000_step_formation_keeps_its_slots_and_its_estimates(tmp_path):
    """2,000 steps (1,000 s, the leader 500 m down its line): over the last 500 each follower's
    relative-position estimate stays within the error of a single bearing fix the deviation
    disk allows, sqrt(2) d^2 sigma_beta / (2 r) (two bearings of noise sigma_beta from the two
    ends of the disk's diameter 2 r, across the line of sight at the slot distance d =
    ||p0||: 1.06 m for the shipped 3 m, 0.05 rad, r = 0.3 m): a filter fusing a bearing each
    step while RAM moves it about that disk does no worse, one lost does far worse (29 m
    RMSE in issue 16). Its mean NEES stays below chi2_3's 99% point (11.34; 3 if consistent),
    and the follower stays within 2 r of its slot: it commands a point of its disk in the
    leader's planned frame; the leader's deviation from its plan and a step's motion noise are
    centimetres, so 2 r (out of its disk by no more than the disk's radius) bounds it."""
    scn, out, wall = _long_formation(tmp_path)
    print("\n" + _formation_figures(scn, out, wall))
    assert set(out) == {1, 2}
    for i, (err, nees, slot) in out.items():
        e_max, slot_max = _formation_bounds(scn, i)
        assert err.max() < e_max
        assert nees.mean() < 11.34  # scipy.stats.chi2.ppf(0.99, 3)
        assert slot.max() < slot_max


def _formation_figures(scn, out, wall) -> str:
    rows = [f"formation seed {scn.seed}: last {TAIL} of {LONG} steps; {wall:.1f} s"]
    for i, (err, nees, slot) in out.items():
        e_max, slot_max = _formation_bounds(scn, i)
        rows.append(
            f"  follower {i}: relative-position error mean {err.mean():.3f} m, max "
            f"{err.max():.3f} m (bound {e_max:.2f}); mean NEES {nees.mean():.2f}; distance "
            f"to slot mean {slot.mean():.3f} m, max {slot.max():.3f} m (bound {slot_max:.2f})"
        )
    return "\n".join(rows)


if __name__ == "__main__":  # other seeds by hand: python -P THIS_FILE NAME SEED [SEED ...]
    import tempfile
    from pathlib import Path

    for seed in sys.argv[2:]:
        with tempfile.TemporaryDirectory() as d:
            if sys.argv[1] == "formation":
                print(_formation_figures(*_long_formation(Path(d), int(seed))), flush=True)
                continue
            print(_figures(*_long_session(sys.argv[1], Path(d), int(seed))), flush=True)
