"""`activesense run mrclam` (distributed CL on real data, the dataset played as the robots'
hardware) gives the estimates of `activesense experiment mrclam` (the library's filter), with
the odometry calibration of the experiment applied to the commands both propagate."""

from pathlib import Path

import numpy as np
import pytest
from sessiontools import check_mcap, run_cli

from activesense.roles import sim
from activesense.runtime import scenario as sc
from activesense.runtime.summary import by_type, read

DATASET = Path(__file__).resolve().parents[3] / "shared" / "data" / "mrclam" / "Dataset6"
STEPS = 160


@pytest.mark.skipif(not DATASET.is_dir(), reason="MR.CLAM Dataset 6 not available")
def test_distributed_mrclam_equals_the_experiment(tmp_path):
    import json

    from activesense.datasets import align, load_mrclam
    from activesense.datasets.mrclam_noise import calibrated
    from activesense.experiments.mrclam import TRAIN_S, MrclamConfig, fitted_config, run_filter

    out = tmp_path / "mrclam"
    # a hang guard, not a timing test: the launcher fits the noise first (300 s of data)
    r = run_cli(
        "run", "mrclam", "--dataset", DATASET, "--steps", STEPS, "--out", out, "--quiet",
        timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    scn = sc.load(out / "scenario.json")
    check_mcap(out / "session.mcap", scn)
    post = {
        k: e[0].msg
        for (_, k), e in by_type(read(out / "session.mcap")["wire"])["posterior"].items()
    }
    cfg = MrclamConfig(
        sigma_v=scn.robots.sigma_v,
        sigma_w=scn.robots.sigma_omega,
        sigma_range=scn.cl.sigma_range,
        sigma_bearing=scn.cl.sigma_bearing,
        sigma_range_landmark=scn.cl.landmark_sigma_range,
        sigma_bearing_landmark=scn.cl.landmark_sigma_bearing,
        init_sigma=scn.robots.pose_sigma0,
        gate_prob=scn.cl.gate_prob,
        method=scn.cl.method,
    )
    # the launcher gave the scenario the experiment's noise: fitted on the first TRAIN_S s
    train = align(load_mrclam(DATASET), scn.dt, duration=TRAIN_S)
    fitted, fit = fitted_config(train, (0.0, float(train.times[-1] - train.times[0])))
    assert cfg == fitted
    # and its odometry calibration, which the player applied to the commands it played
    assert fit.calibration is not None
    np.testing.assert_array_equal(scn.odometry_calibration, fit.calibration.rows())
    assert any(abs(a - 1.0) > 1e-3 for a, _, _ in scn.odometry_calibration)  # not the identity
    # labelled with its own dataset, robots numbered as everywhere
    assert json.loads((out / "summary.json").read_text())["dataset"] == "Dataset6"
    assert scn.description.startswith("MR.CLAM Dataset6 replayed, 5 robots")
    run = sim.recording_of(scn)
    ref = run_filter(calibrated(run, fit.calibration), cfg, "cl-landmarks")
    n_meas = sum(len(run.rel[k]) + len(run.lm[k]) for k in range(1, STEPS))
    assert n_meas > 20  # the compared span does have updates
    assert sorted(post) == list(range(STEPS))
    for k in range(STEPS):
        np.testing.assert_allclose(post[k].x, ref["x"][k], rtol=0, atol=1e-9, err_msg=f"step {k}")
        blocks = [post[k].P[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] for i in range(5)]
        np.testing.assert_allclose(blocks, ref["P"][k], rtol=0, atol=1e-9)
