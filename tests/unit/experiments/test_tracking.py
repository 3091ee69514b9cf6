"""Section 3.7 studies, reduced (few trials and steps): real properties of the results."""

import argparse

import numpy as np
import pytest

from activesense.experiments.tracking import (
    TrackingConfig,
    run_study,
    run_trial,
    summary,
    three_sensor_config,
    two_sensor_config,
)


@pytest.fixture(scope="module")
def study3():
    return run_study(three_sensor_config(trials=2, steps=12))


def test_gsr_beats_random_motion_and_matches_gbes(study3):
    s = summary(study3)
    assert s["GSR"]["mean_trace"] < s["RM"]["mean_trace"]
    assert s["GSR"]["mean_trace"] <= 1.02 * s["GBES"]["mean_trace"]
    assert s["GSR"]["mean_trace"] <= 1.0001 * s["GDC"]["mean_trace"]


def test_common_random_numbers_and_shapes(study3):
    t = study3["time"]
    assert t.shape == (13,) and np.isclose(t[-1], 1.2)
    ref = study3["GSR"]["typical"]["target"]
    for m in study3["methods"]:
        d = study3[m]
        assert d["trace"].shape == (2, 13) and d["error"].shape == (2, 13)
        # same truth for every strategy: the target does not depend on the sensors
        np.testing.assert_array_equal(d["typical"]["target"], ref)
        np.testing.assert_array_equal(
            d["typical"]["sensors"][0], study3["GSR"]["typical"]["sensors"][0]
        )
        assert np.all(np.isfinite(d["trace"])) and np.all(d["trace"] > 0)


def test_constraints_hold_along_the_run():
    cfg = two_sensor_config(trials=1, steps=15, methods=("GSR",))
    out = run_trial(cfg, 0, "GSR", keep_states=True)
    S = out["sensors"]
    step = np.hypot(*(S[1:] - S[:-1]).transpose(2, 0, 1))
    assert np.all(step <= cfg.v_max * cfg.dt + 1e-9)  # Eq. (3.27)
    assert len(out["states"]) == 15


def test_config_validation():
    with pytest.raises(ValueError, match="sensors"):
        TrackingConfig()
    with pytest.raises(ValueError, match="trials"):
        two_sensor_config(trials=0)
    with pytest.raises(ValueError, match="methods"):
        two_sensor_config(methods=("XYZ",))
    with pytest.raises(ValueError, match="dt"):
        two_sensor_config(dt=-0.1)


def test_launch_script_writes_csv_png_json(tmp_path):
    from activesense.launch_scripts.experiments import tracking as script

    args = argparse.Namespace(
        name="tracking-2",
        out=str(tmp_path),
        quiet=True,
        json=False,
        trials=1,
        steps=4,
        seed=0,
        methods=["GSR", "RM"],
    )
    assert script.main(args) == 0
    for f in (
        "mean.csv",
        "typical.csv",
        "trace_mean.png",
        "error_mean.png",
        "summary.json",
        "trajectories.png",
    ):
        assert (tmp_path / f).stat().st_size > 0
    lines = (tmp_path / "mean.csv").read_text().splitlines()
    assert lines[0].startswith("time_s,GSR_mean_trace") and len(lines) == 6
