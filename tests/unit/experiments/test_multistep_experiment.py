"""Section 4.5 experiment, reduced: trials, the RMS metric, the command's outputs."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from activesense.experiments import multistep as ex


def test_rms_error_is_the_mean_over_steps_of_the_rms_over_trials():
    e = np.array([[3.0, 0.0, 1.0], [4.0, 2.0, 1.0]])  # 2 trials x 3 steps
    want = (math.sqrt((9 + 16) / 2) + math.sqrt(4 / 2) + 1.0) / 3
    assert ex.rms_error(e) == pytest.approx(want, rel=1e-15)
    with pytest.raises(ValueError, match="errors"):
        ex.rms_error(np.zeros(3))


def test_trials_share_their_random_draws_and_respect_the_motion_limits():
    setup = ex.MultistepSetup(q=1e-6, steps=12, grid_angles=6, grid_radii=1)
    seed = ex.trial_seed(0, setup.q, 2, 0)
    runs = {
        m: ex.run_trial(setup, m, 2, True, np.random.default_rng(seed))
        for m in ("GSR", "GSR-multistart", "OSA", "GBES")
    }
    for res in runs.values():
        assert res.errors.shape == (12,) and res.traces.shape == (12,)
        assert np.all(np.isfinite(res.errors)) and np.all(res.traces > 0)
        steps = np.linalg.norm(np.diff(res.sensor, axis=0), axis=1)
        assert np.all(steps <= setup.r * (1 + 1e-9))
        # the sensor starts in the 5 m circle about the centre, 20 m ahead of the target
        assert np.linalg.norm(res.sensor[0] - np.array([-16.0, 12.0])) <= 5.0
        # the diagnostics, recomputed here from the recorded trajectories
        e = res.truth[1:] - res.estimate[1:]
        assert np.allclose(res.errors, np.linalg.norm(e, axis=1), rtol=1e-12)
        nees = [e[i] @ np.linalg.inv(res.pos_cov[i + 1]) @ e[i] for i in range(12)]
        assert np.allclose(res.nees, nees, rtol=1e-9)
        assert np.allclose(res.traces, np.trace(res.pos_cov[1:], axis1=1, axis2=2), rtol=1e-12)
        d = np.linalg.norm(res.sensor[1:] - res.truth[1:], axis=1)
        assert np.allclose(res.true_distance, d, rtol=1e-12)
    # common random numbers: same start and same target trajectory for every strategy
    for m in ("OSA", "GBES", "GSR-multistart"):
        assert np.array_equal(runs[m].truth, runs["GSR"].truth)
        assert np.array_equal(runs[m].sensor[0], runs["GSR"].sensor[0])
    # the distance-only EKF reduces the initial uncertainty (tr P(0|0) = 8 m^2)
    assert runs["GSR"].traces[-1] < 8.0


def test_start_circle_is_20_m_ahead_of_the_target():
    assert ex.start_circle_centre([0.0, 0.0, -8.0, 6.0]) == pytest.approx((-16.0, 12.0))
    assert ex.start_circle_centre([1.0, 2.0, 0.0, 3.0], 5.0) == pytest.approx((1.0, 7.0))
    assert ex.MultistepSetup().sensor_center == pytest.approx((-16.0, 12.0))
    assert ex.MultistepSetup(sensor_center=(12, 16)).sensor_center == (12.0, 16.0)
    with pytest.raises(ValueError, match="velocity"):
        ex.start_circle_centre([0.0, 0.0, 0.0, 0.0])
    # Figure 4.9's axes hold the circle about (-16, 12) and not the one about (12, 16)
    for (x0, x1), (y0, y1) in ex.FIGURE_4_9_AXES.values():
        assert x0 <= -21 and -11 <= x1 and y0 <= 7 and 17 <= y1
        assert 12 - 5 > x1


def test_nees_summary_against_the_chi2_closed_form():
    # 2 degrees of freedom: P(chi2_2 <= x) = 1 - exp(-x / 2), so the 95 % band of one trial
    # is [-2 ln 0.975, -2 ln 0.025]
    one = ex.nees_summary(np.array([[0.01, 1.0, 2.0, 8.0]]))
    assert one["lo"] == pytest.approx(-2 * math.log(0.975), rel=1e-9)
    assert one["hi"] == pytest.approx(-2 * math.log(0.025), rel=1e-9)
    assert one["in_band"] == pytest.approx(0.5)
    assert one["mean"] == pytest.approx(11.01 / 4)
    many = ex.nees_summary(np.full((50, 3), 2.0))
    assert many["lo"] < 2.0 < many["hi"] and many["in_band"] == 1.0
    with pytest.raises(ValueError, match="nees"):
        ex.nees_summary(np.zeros(3))


def test_trial_seeds_differ_by_row_and_trial():
    seeds = {tuple(ex.trial_seed(0, q, K, j)) for q in (1.0, 1e-6) for K in (2, 3) for j in (0, 1)}
    assert len(seeds) == 8


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"q": 0.0}, "q must"),
        ({"steps": 0}, "steps"),
        ({"P0_diag": (1, 1, 1)}, "P0_diag"),
        ({"rho_sigmas": -1.0}, "rho_sigmas"),
    ],
)
def test_setup_validates(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ex.MultistepSetup(**kwargs)


def test_command_writes_tables_figures_and_json(tmp_path, capsys):
    from activesense.launch_scripts.cli import main

    rc = main(
        [
            "experiment",
            "multistep",
            "--trials",
            "2",
            "--steps",
            "6",
            "--ks",
            "2",
            "3",
            "5",
            "--qs",
            "1e-6",
            "--workers",
            "1",
            "--quiet",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    with open(tmp_path / "table_4_2.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["K"] for r in rows] == ["2", "3", "5"]
    for r in rows:  # the comparison with the dissertation, from the cells themselves
        cells = {m: float(r[m]) for m in ("GBES", "GSR", "OSA") if r[m]}
        assert r["order"] == " < ".join(sorted(cells, key=cells.get))
        assert r["diss_order"].split(" < ")[0] in cells
        for m, v in cells.items():
            assert float(r[f"{m}_lo"]) <= v <= float(r[f"{m}_hi"])
            assert r[f"{m}_within_25"] == str(abs(v / float(r[f"diss_{m}"]) - 1) <= 0.25)
    assert all(float(r["GSR"]) > 0 and float(r["OSA"]) > 0 for r in rows)
    assert float(rows[0]["GBES"]) > 0 and rows[2]["GBES"] == ""  # GBES for K <= 3 only
    assert all(float(r["GSR_nees"]) > 0 for r in rows)
    assert rows[0]["diss_GSR"] == "0.6292"  # Table 4.2 beside ours
    for n in ("4_3", "4_4", "4_5", "4_6", "4_7", "4_8", "4_9"):
        assert (tmp_path / f"fig_{n}.png").stat().st_size > 1000
    summary = json.loads((tmp_path / "multistep.json").read_text())
    assert summary["trials"] == 2 and "q=1e-06" in summary["tables"]
    assert summary["P0_diag"] == [4.0, 4.0, 100.0, 100.0] and summary["bootstrap"] == 2000
    assert summary["comparison"]["cells"] == 8 and summary["comparison"]["rows"] == 3
    assert summary["sensor_center"] == [-16.0, 12.0] and summary["rho_sigmas"] == 3.0
    assert set(summary["nees"]["q=1e-06 K=5 GSR inflate=True"]) >= {"mean", "in_band"}
    check = summary["figure_4_9_check"]
    assert set(check["methods"]) == {"GSR", "OSA"}
    assert check["circle_fits_axes"] == {"GSR": True, "OSA": True}
    with open(tmp_path / "per_trial.csv") as f:
        trials = list(csv.DictReader(f))
    assert len(trials) == 2 * len(summary["per_trial"])
    assert all(float(t["min_true_distance"]) >= 0 for t in trials)
    out = capsys.readouterr().out
    assert "table_4_2" in out and "Figure 4.9 check" in out and "NEES" in out


def _population(rng, n, steps=5, scale=1.0):
    """Errors of ``n`` trials: the norms of 2-D Gaussian errors whose size grows over steps."""
    s = scale * np.linspace(0.5, 2.0, steps)
    return np.hypot(rng.standard_normal((n, steps)), rng.standard_normal((n, steps))) * s


def test_bootstrap_intervals_cover_the_population_value():
    # Draws of 50 trials from a large population: the 95 % interval of each draw's RMS holds
    # the population's RMS in about 95 % of the draws (a binomial band for 200 draws).
    rng = np.random.default_rng(3)
    pop = _population(rng, 200_000)
    truth = ex.rms_error(pop)
    hits = 0
    for i in range(200):
        sample = pop[rng.integers(0, len(pop), 50)]
        lo, hi = ex.bootstrap_rms({"GSR": sample}, n_boot=400, seed=i)["ci"]["GSR"]
        assert lo <= ex.rms_error(sample) <= hi
        hits += lo <= truth <= hi
    assert 176 <= hits <= 198  # 95 % of 200 is 190; the band is about +-3 sigma


def test_bootstrap_differences_are_paired_over_the_shared_trials():
    rng = np.random.default_rng(4)
    a = _population(rng, 50)
    b = 1.03 * a  # 3 % worse on every trial: the cells' intervals overlap, the pair is decided
    out = ex.bootstrap_rms({"GSR": a, "OSA": b, "GBES": a.copy()}, n_boot=500)
    (_, ahi), (blo, bhi) = out["ci"]["GSR"], out["ci"]["OSA"]
    assert blo < ahi  # unpaired, the two would look the same
    lo, hi = out["diff"][("GSR", "OSA")]
    assert hi < 0 and out["resolved"][("GSR", "OSA")]
    assert lo == pytest.approx(-0.03 * bhi / 1.03, rel=0.2)
    assert out["diff"][("GSR", "GBES")] == (0.0, 0.0) and not out["resolved"][("GSR", "GBES")]
    # an independent, equally good strategy: the interval of the difference holds 0
    c = _population(np.random.default_rng(5), 50)
    out = ex.bootstrap_rms({"GSR": a, "OSA": c}, n_boot=500)
    lo, hi = out["diff"][("GSR", "OSA")]
    assert lo < 0 < hi and not out["resolved"][("GSR", "OSA")]


@pytest.mark.parametrize(
    "errors, kwargs, match",
    [
        ({}, {}, "at least one"),
        ({"GSR": np.ones((3, 2)), "OSA": np.ones((4, 2))}, {}, "trials"),
        ({"GSR": np.ones(3)}, {}, "n_trials, m_steps"),
        ({"GSR": np.ones((3, 2))}, {"n_boot": 10}, "n_boot"),
        ({"GSR": np.ones((3, 2))}, {"level": 1.0}, "level"),
    ],
)
def test_bootstrap_validates(errors, kwargs, match):
    with pytest.raises(ValueError, match=match):
        ex.bootstrap_rms(errors, **kwargs)


def test_row_order_sorts_and_skips_missing_cells():
    assert ex.row_order({"GBES": None, "GSR": 0.5, "OSA": 0.4}) == ["OSA", "GSR"]
    assert ex.row_order({"GBES": 1.72, "GSR": 1.71, "OSA": 1.70}) == ["OSA", "GSR", "GBES"]
