"""MR.CLAM experiment on a short slice of Dataset 6: CL beats odometry, landmarks beat both."""

from pathlib import Path

import numpy as np
import pytest

from activesense.datasets import align, load_mrclam
from activesense.experiments.mrclam import MrclamConfig, evaluate, run_filter

DATA = Path(__file__).resolve().parents[4] / "shared" / "data" / "mrclam" / "Dataset6"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"MR.CLAM Dataset6 not at {DATA}")


@pytest.fixture(scope="module")
def run():
    # Seconds 20-120: the robots are moving and see each other and the landmarks.
    return align(load_mrclam(DATA), 0.1, start=20.0, duration=100.0)


def test_landmarks_reduce_rmse_below_odometry(run):
    cfg = MrclamConfig()
    res = {m: evaluate(run, run_filter(run, cfg, m)) for m in ("odometry", "cl-landmarks")}
    odo = res["odometry"]["rmse"]
    cl = res["cl-landmarks"]["rmse"]
    assert cl.mean() < 0.5 * odo.mean()
    assert np.all(np.isfinite(res["cl-landmarks"]["nees"]))


def test_config_validation():
    with pytest.raises(ValueError, match="sigma_v"):
        MrclamConfig(sigma_v=0.0)
    with pytest.raises(ValueError, match="gate_prob"):
        MrclamConfig(gate_prob=1.0)


def test_command_writes_outputs(tmp_path):
    import json

    from activesense.launch_scripts.cli import main

    out = tmp_path / "mrclam"
    args = ["experiment", "mrclam", "--dataset", str(DATA), "--dt", "0.1", "--start", "20"]
    args += ["--duration", "60", "--train-seconds", "30", "--horizon", "2"]
    assert main(args + ["--quiet", "--out", str(out)]) == 0
    for name in ("mrclam.csv", "mrclam.json", "mrclam_trajectories.png", "mrclam_errors.png"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "mrclam.json").read_text())
    assert set(summary["results"]) == {"odometry", "cl-robots", "cl-landmarks"}
    assert summary["dropped_unknown_barcodes"] > 0
    # the fitted noise, written with the split it was fitted on; the checks beside it
    assert set(summary["fits"]) == {"first", "first-per-robot", "half1->half2", "half2->half1"}
    first = summary["fits"]["first"]
    assert first["train_s"] == [0.0, 30.0] and first["pooled"] is True
    assert first["horizon_s"] == 2.0
    assert summary["runs"]["first"]["eval_s"] == [30.0, 60.0]
    assert summary["runs"]["first"]["config"]["sigma_v"] == first["sigma_v"][0]
    assert len(set(summary["fits"]["first-per-robot"]["sigma_v"])) == 5
    # the odometry calibrated first, per robot, with standard errors; on by default
    assert summary["calibration"] is True
    cal = first["calibration"]
    assert len(cal["scale_v"]) == len(cal["se_bias_w"]) == 5
    assert all(0.5 < a < 1.5 for a in cal["scale_v"] + cal["scale_w"])
    # robots numbered 0..4 everywhere (robot i is the dataset's Robot{i+1})
    assert summary["robots"] == {f"robot{i}": f"Robot{i + 1}" for i in range(5)}
    header = (out / "mrclam.csv").read_text().splitlines()[0].split(",")
    assert [h for h in header if h.startswith("rmse_robot")] == [f"rmse_robot{i}" for i in range(5)]


def test_a_session_is_labelled_with_its_own_dataset(tmp_path):
    """A copy of the dataset under another folder name is named by that name, not by 6."""
    import json

    from activesense.launch_scripts.cli import main

    other = tmp_path / "Dataset9"
    other.mkdir()
    for f in DATA.iterdir():
        (other / f.name).symlink_to(f)
    out = tmp_path / "out"
    args = ["experiment", "mrclam", "--dataset", str(other), "--dt", "0.1", "--start", "20"]
    args += ["--duration", "40", "--train-seconds", "20", "--horizon", "2", "--no-checks"]
    args += ["--quiet", "--out", str(out)]
    assert main(args) == 0
    summary = json.loads((out / "mrclam.json").read_text())
    assert summary["dataset"] == "Dataset9"
    assert set(summary["fits"]) == {"first"}
    assert "Dataset 6" not in (out / "mrclam.json").read_text()


def test_fixed_noise_overrides_the_fit(tmp_path):
    import json

    from activesense.launch_scripts.cli import main

    out = tmp_path / "out"
    args = ["experiment", "mrclam", "--dataset", str(DATA), "--dt", "0.1", "--duration", "20"]
    args += ["--train-seconds", "10", "--noise", "0.1,0.2,0.3,0.04", "--sigma-w", "0.25"]
    assert main(args + ["--quiet", "--out", str(out)]) == 0
    summary = json.loads((out / "mrclam.json").read_text())
    cfg = summary["runs"]["first"]["config"]
    assert (cfg["sigma_v"], cfg["sigma_w"], cfg["sigma_range"], cfg["sigma_bearing"]) == (
        0.1, 0.25, 0.3, 0.04,
    )  # fmt: skip
    assert summary["fits"] == {} and summary["noise"] == "fixed (--noise)"


def test_training_longer_than_the_run_exits_2(tmp_path, capsys):
    from activesense.launch_scripts.cli import main

    args = ["experiment", "mrclam", "--dataset", str(DATA), "--dt", "0.1", "--duration", "10"]
    assert main(args + ["--train-seconds", "30", "--quiet", "--out", str(tmp_path)]) == 2
    assert "--train-seconds" in capsys.readouterr().err


def test_fit_on_dataset_is_finite_and_gates_outliers():
    """On the real data: every fitted sigma is positive and finite, the effective measurement
    sigmas are at least the white ones (correlated residuals), and some residuals are gated
    out (misidentified barcodes exist)."""
    from activesense.datasets import fit_noise

    run = align(load_mrclam(DATA), 0.1, duration=120.0)
    fit = fit_noise(run, (0.0, 120.0), horizon_s=10.0)
    for name in ("sigma_v", "sigma_w", "sigma_range", "sigma_bearing"):
        v = getattr(fit, name)[0]
        assert np.isfinite(v) and v > 0, name
    assert fit.sigma_range[0] >= fit.sigma_range_white[0]
    assert fit.sigma_bearing[0] >= fit.sigma_bearing_white[0]
    assert fit.counts["inliers"] < fit.counts["residuals"]


def test_no_calibration_propagates_the_raw_commands(tmp_path):
    """--no-calibration: no calibration fitted, and the odometry-only filter then runs on the
    raw commands (other estimates than with the calibration)."""
    import json

    from activesense.launch_scripts.cli import main

    base = ["experiment", "mrclam", "--dataset", str(DATA), "--dt", "0.1", "--start", "20"]
    base += ["--duration", "40", "--train-seconds", "20", "--horizon", "2", "--no-checks"]
    runs = {}
    for label, extra in (("cal", []), ("raw", ["--no-calibration"])):
        out = tmp_path / label
        assert main(base + extra + ["--quiet", "--out", str(out)]) == 0
        runs[label] = json.loads((out / "mrclam.json").read_text())
    assert runs["raw"]["calibration"] is False
    assert runs["raw"]["fits"]["first"]["calibration"] is None
    assert runs["cal"]["fits"]["first"]["calibration"] is not None
    rmse = {k: r["results"]["odometry"]["rmse"] for k, r in runs.items()}
    assert rmse["cal"] != rmse["raw"]
