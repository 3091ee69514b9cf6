"""MR.CLAM loader on Dataset 6: barcodes, unknown barcodes dropped, alignment, odometry pieces."""

from pathlib import Path

import numpy as np
import pytest

from activesense.datasets import align, load_mrclam

DATA = Path(__file__).resolve().parents[4] / "shared" / "data" / "mrclam" / "Dataset6"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"MR.CLAM Dataset6 not at {DATA}")


@pytest.fixture(scope="module")
def data():
    return load_mrclam(DATA)


def test_barcodes_and_landmarks(data):
    assert data.n_robots == 5
    assert data.landmark_ids.tolist() == list(range(6, 21))
    assert data.landmarks.shape == (15, 2)
    # Barcodes 34, 43, 50, 52 are not in the table: 2 + 1 + 3 + ... of them, all dropped.
    raw = np.concatenate([np.loadtxt(DATA / f"Robot{i}_Measurement.dat") for i in range(1, 6)])
    unknown = np.isin(raw[:, 1].astype(int), [34, 43, 50, 52])
    assert data.dropped == int(unknown.sum()) > 0
    subj = np.concatenate([m[:, 1] for m in data.measurements])
    assert subj.min() >= 1 and subj.max() <= 20
    assert len(subj) == len(raw) - data.dropped


def test_alignment_first_minute(data):
    dt = 0.1
    run = align(data, dt, duration=60.0)
    assert np.allclose(np.diff(run.times), dt)
    assert run.truth.shape == (len(run.times), 5, 3)
    assert not np.isnan(run.truth).any()  # all ground truth spans cover the first minute
    # Odometry pieces tile each step exactly.
    for k in range(1, len(run.times)):
        for i in range(5):
            assert np.isclose(run.segments[k][i][:, 2].sum(), dt)
    # Robot-to-robot measurements: observer != observed, both robots; landmarks index 0..14.
    rel = np.concatenate(run.rel)
    assert len(rel) and np.all(rel[:, 0] != rel[:, 1]) and rel[:, :2].max() <= 4
    lm = np.concatenate(run.lm)
    assert len(lm) and lm[:, 1].min() >= 0 and lm[:, 1].max() <= 14


def test_truth_is_nan_outside_span(data):
    run = align(data, 1.0)
    # Robot 1's ground truth ends about 128 s before the others'.
    last_valid = np.flatnonzero(~np.isnan(run.truth[:, 0, 0]))[-1]
    assert run.times[-1] - run.times[last_valid] > 100.0
    assert not np.isnan(run.truth[:, 1, 0]).any()


def test_bad_arguments(tmp_path, data):
    with pytest.raises(FileNotFoundError):
        load_mrclam(tmp_path / "nope")
    with pytest.raises(ValueError, match="dt"):
        align(data, 0.0)
