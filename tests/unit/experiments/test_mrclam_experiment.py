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
    args = ["experiment", "mrclam", "--dataset", str(DATA), "--dt", "0.1", "--duration", "15"]
    assert main(args + ["--quiet", "--out", str(out)]) == 0
    for name in ("mrclam.csv", "mrclam.json", "mrclam_trajectories.png", "mrclam_errors.png"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "mrclam.json").read_text())
    assert set(summary["results"]) == {"odometry", "cl-robots", "cl-landmarks"}
    assert summary["dropped_unknown_barcodes"] > 0
