"""Section 3.8 in simulation (``activesense experiment pioneer``): the set-up, the quoted numbers
computed from the series, the steady state against the Riccati equation, the command's files."""

import argparse
import csv
import json
import math

import numpy as np
import pytest
import scipy.linalg

from activesense.experiments import pioneer
from activesense.experiments.tracking import run_trial, two_sensor_config


@pytest.fixture(scope="module")
def figure_run():
    cfg = pioneer.pioneer_config()
    return cfg, run_trial(cfg, 0, "GSR", keep_states=True)


def test_the_set_up_is_the_text_s(figure_run):
    cfg, out = figure_run
    np.testing.assert_array_equal(out["sensors"][0], [[0.20, 1.69], [2.34, 0.17]])
    np.testing.assert_array_equal(out["target"][0], [0.23, 0.16])
    assert out["error"].shape == (61,)  # 30 s at 0.5 s
    # Eq. (3.27): no sensor moves more than v_max dt = 0.06 m in a step
    step = np.hypot(*(out["sensors"][1:] - out["sensors"][:-1]).transpose(2, 0, 1))
    assert np.all(step <= 0.12 * 0.5 + 1e-9)


def test_the_speed_variant_keeps_start_and_heading():
    a, b = pioneer.pioneer_config(), pioneer.pioneer_config(target_speed=0.1)
    assert a.x0[:2] == b.x0[:2]
    assert math.isclose(math.hypot(b.x0[2], b.x0[3]), 0.1)
    assert math.isclose(math.atan2(b.x0[3], b.x0[2]), math.atan2(0.01, 0.05))
    with pytest.raises(ValueError, match="target_speed"):
        pioneer.pioneer_config(target_speed=-0.1)


def test_fixed_sensor_starts_are_validated_and_leave_the_other_draws_alone():
    with pytest.raises(ValueError, match="sensor_start"):
        two_sensor_config(sensor_start=((0.0, 0.0),))  # one pair for two sensors
    with pytest.raises(ValueError, match="sensor_start"):
        two_sensor_config(sensor_start=((0.0, 0.0), (1.0, float("nan"))))
    free = run_trial(two_sensor_config(steps=5, methods=("RM",)), 0, "RM")
    fixed = run_trial(
        two_sensor_config(steps=5, methods=("RM",), sensor_start=((10.0, 15.0), (14.0, 17.0))),
        0,
        "RM",
    )
    np.testing.assert_array_equal(fixed["sensors"][0], [[10.0, 15.0], [14.0, 17.0]])
    assert not np.array_equal(free["sensors"][0], fixed["sensors"][0])
    np.testing.assert_array_equal(free["target"], fixed["target"])  # same truth draws


def test_steady_state_sigma_is_the_riccati_solution_with_both_sensors_at_rho(figure_run):
    """Closed form: at distance rho = 1 m a sensor with sigma_d = 0.05 m and sigma_theta =
    0.05 rad gives position information 1/sigma_d^2 radially and 1/(rho sigma_theta)^2 = the same
    tangentially, 400 I whatever its direction; two give 800 I, so at steady state each axis is a
    1-D constant-velocity filter with a position measurement of variance 1/800, whose
    covariance solves the discrete algebraic Riccati equation."""
    cfg, out = figure_run
    # the last move was decided from c = p_S(K-1) - p_hat(K|K-1): so p_hat(K|K-1) is known
    prior_cov, c = out["states"][-1]
    predicted = out["sensors"][-2] - c
    d = np.hypot(*(out["sensors"][-1] - predicted).T)
    np.testing.assert_allclose(d, 1.0, rtol=1e-6)  # GSR brought both to rho, Eq. (3.28)
    dt, q = 0.5, 1e-6
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    H = np.array([[1.0, 0.0]])
    R = np.array([[1.0 / 800.0]])
    Pp = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)
    P = Pp - Pp @ H.T @ np.linalg.solve(H @ Pp @ H.T + R, H @ Pp)
    np.testing.assert_allclose(out["pos_cov"][-1], P[0, 0] * np.eye(2), rtol=0.01, atol=1e-7)


def test_gsr_matches_the_exhaustive_search_at_every_step_of_the_run(figure_run):
    """Independent reference: GBES (a dense grid of every combination, Section 3.7) on the
    states the run's GSR decided from; Eq. (3.26)'s trace of both choices."""
    from activesense.tracking.information import objective
    from activesense.tracking.multi import gbes, gsr

    cfg, out = figure_run
    sensors = list(cfg.sensors)
    r = cfg.v_max * cfg.dt
    for prior_cov, c in out["states"]:
        f_gsr = objective(prior_cov, gsr(prior_cov, c, r, cfg.rho, sensors), sensors)
        f_gbes = objective(prior_cov, gbes(prior_cov, c, r, cfg.rho, sensors, cells=96), sensors)
        assert f_gsr <= f_gbes * (1 + 1e-3)


def test_quoted_numbers_of_a_hand_made_series():
    # 4 steps of 0.5 s; the target moves 0.3 m then 0.4 m then stays, then 0.5 m
    run = {
        "error": np.array([0.28, 0.04, 0.06, 0.01, 0.02]),
        "trace": np.array([0.2, 0.01, 0.002, 0.0008, 0.0004]),
        "nees": np.array([0.5, 1.0, 12.0, 3.0, 9.0]),
        "target": np.array([[0.0, 0.0], [0.3, 0.0], [0.3, 0.4], [0.3, 0.4], [0.6, 0.8]]),
        "sensors": np.array(
            [[[0.0, 2.0], [2.0, 0.0]]] * 4 + [[[-0.5, 0.8], [0.6, 3.8]]], dtype=float
        ),
    }
    q = pioneer.quoted(run, 0.5)
    assert q["initial_error_m"] == 0.28 and q["first_step_error_m"] == 0.04
    assert q["frac_later_below_0.05"] == pytest.approx(2 / 3)  # 0.06 is not below
    # the second half: k > 2, traces 0.0008 and 0.0004
    assert q["steady_sigma_per_axis_m"] == pytest.approx(math.sqrt(0.0006 / 2))
    assert q["steady_sqrt_trace_m"] == pytest.approx(math.sqrt(0.0006))
    assert q["frac_inside_3sigma"] == pytest.approx(3 / 4)  # 12 > 9, 9 is on the ellipse
    assert q["target_speed_mps"] == pytest.approx(1.2 / 2.0)
    assert q["duration_s"] == 2.0
    assert q["final_sensor_distance_m"] == pytest.approx((1.1 + 3.0) / 2)
    assert q["extent_m"] == pytest.approx([2.5, 3.8])
    assert q["outside_region_m"] == pytest.approx(0.8)  # y = 3.8 over the 3 m side
    with pytest.raises(ValueError, match="K >= 1"):
        pioneer.quoted({k: v[:1] for k, v in run.items()}, 0.5)


def _column(rows, name):
    return np.array([float(r[name]) for r in rows])


def test_the_command_writes_its_files_and_the_summary_follows_the_series(tmp_path):
    from activesense.launch_scripts.experiments import pioneer as script

    args = argparse.Namespace(out=str(tmp_path), quiet=True, json=False, trials=3, steps=8, seed=0)
    assert script.main(args) == 0
    for f in (
        "fig3_16_setup.png",
        "fig3_17_trace.png",
        "fig3_18_error.png",
        "fig3_19_trajectories.png",
        "series.csv",
        "trials.csv",
        "quoted_trials.csv",
        "summary.json",
    ):
        assert (tmp_path / f).stat().st_size > 0, f
    with open(tmp_path / "series.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 9
    e, tr, eps = _column(rows, "error"), _column(rows, "trace"), _column(rows, "nees")
    dx = _column(rows, "estimate_x") - _column(rows, "target_x")
    dy = _column(rows, "estimate_y") - _column(rows, "target_y")
    np.testing.assert_allclose(e, np.hypot(dx, dy), rtol=1e-12)
    np.testing.assert_allclose(tr, _column(rows, "P11") + _column(rows, "P22"), rtol=1e-12)
    summ = json.loads((tmp_path / "summary.json").read_text())
    c = summ["as_stated"]["compare"]
    assert c["initial_error_m"]["text"] == 0.28
    assert c["initial_error_m"]["run0"] == pytest.approx(math.hypot(0.23, 0.16))
    assert c["first_step_error_m"]["run0"] == pytest.approx(e[1])
    assert c["frac_later_below_0.05"]["run0"] == pytest.approx(np.mean(e[2:] < 0.05))
    assert c["steady_sigma_per_axis_m"]["run0"] == pytest.approx(np.sqrt(tr[5:].mean() / 2))
    assert c["frac_inside_3sigma"]["run0"] == pytest.approx(np.mean(eps[1:] <= 9.0))
    with open(tmp_path / "quoted_trials.csv") as fh:
        per_trial = [r for r in csv.DictReader(fh) if r["variant"] == "as_stated"]
    assert len(per_trial) == 3
    first = np.array([float(r["first_step_error_m"]) for r in per_trial])
    assert c["first_step_error_m"]["median"] == pytest.approx(np.median(first))
    assert summ["as_stated"]["trials"] == 3 and "consistency" in summ["as_stated"]
    assert summ["speed_0.1"]["compare"]["target_speed_mps"]["text"] == 0.1
