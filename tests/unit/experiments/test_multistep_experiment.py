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
        for m in ("GSR", "OSA", "GBES")
    }
    for res in runs.values():
        assert res.errors.shape == (12,) and res.traces.shape == (12,)
        assert np.all(np.isfinite(res.errors)) and np.all(res.traces > 0)
        steps = np.linalg.norm(np.diff(res.sensor, axis=0), axis=1)
        assert np.all(steps <= setup.r * (1 + 1e-9))
        # the sensor starts in the 5 m circle about the assumed centre
        assert np.linalg.norm(res.sensor[0] - np.array(setup.sensor_center)) <= 5.0
    # common random numbers: same start and same target trajectory for every strategy
    for m in ("OSA", "GBES"):
        assert np.array_equal(runs[m].truth, runs["GSR"].truth)
        assert np.array_equal(runs[m].sensor[0], runs["GSR"].sensor[0])
    # the distance-only EKF reduces the initial uncertainty (tr P(0|0) = 8 m^2)
    assert runs["GSR"].traces[-1] < 8.0


def test_trial_seeds_differ_by_row_and_trial():
    seeds = {tuple(ex.trial_seed(0, q, K, j)) for q in (1.0, 1e-6) for K in (2, 3) for j in (0, 1)}
    assert len(seeds) == 8


@pytest.mark.parametrize(
    "kwargs,match",
    [({"q": 0.0}, "q must"), ({"steps": 0}, "steps"), ({"P0_diag": (1, 1, 1)}, "P0_diag")],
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
    assert [r["K"] for r in rows] == ["2", "3"]
    assert all(float(r["GSR"]) > 0 and float(r["OSA"]) > 0 and float(r["GBES"]) > 0 for r in rows)
    assert rows[0]["diss_GSR"] == "0.6292"  # Table 4.2 beside ours
    for n in ("4_3", "4_4", "4_5", "4_6", "4_7", "4_8"):
        assert (tmp_path / f"fig_{n}.png").stat().st_size > 1000
    summary = json.loads((tmp_path / "multistep.json").read_text())
    assert summary["trials"] == 2 and "q=1e-06" in summary["tables"]
    assert "table_4_2" in capsys.readouterr().out
