"""MR.CLAM input errors name the file and its line: a file cut mid-line, a garbage line, a file
with only its header, a non-finite value, a wrong column count (small synthetic datasets)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from activesense.datasets import load_mrclam
from activesense.datasets.mrclam import MrclamFileError

HEADER = "# UTIAS Multi-Robot Cooperative Localization and Mapping Dataset\n# synthetic\n# x\n# y\n"
N_ROBOTS = 2


def _rows(rows) -> str:
    return "".join(" \t ".join(f"{v:.3f}" for v in r) + "\n" for r in rows)


def make_dataset(folder: Path) -> dict[str, int]:
    """A two-robot MR.CLAM folder; returns each file's number of data rows."""
    folder.mkdir()
    files = {
        "Barcodes.dat": [(1, 5), (2, 14), (3, 41)],
        "Landmark_Groundtruth.dat": [(3, 1.0, 2.0, 0.01, 0.01)],
    }
    for i in range(1, N_ROBOTS + 1):
        t = 100.0 + np.arange(6) * 0.5
        files[f"Robot{i}_Odometry.dat"] = [(tk, 0.1, 0.0) for tk in t]
        files[f"Robot{i}_Measurement.dat"] = [(tk, 41, 2.0, 0.1) for tk in t[1::2]]
        files[f"Robot{i}_Groundtruth.dat"] = [(tk, 0.05 * k, i, 0.0) for k, tk in enumerate(t)]
    for name, rows in files.items():
        (folder / name).write_text(HEADER + _rows(rows))
    return {name: len(rows) for name, rows in files.items()}  # type: ignore[arg-type]


@pytest.fixture
def dataset(tmp_path):
    folder = tmp_path / "Dataset"
    return folder, make_dataset(folder)


def _line_count(path: Path) -> int:
    return len(path.read_text().splitlines())


def test_the_synthetic_dataset_reads(dataset):
    folder, counts = dataset
    data = load_mrclam(folder, n_robots=N_ROBOTS)
    assert [len(o) for o in data.odometry] == [counts["Robot1_Odometry.dat"]] * N_ROBOTS
    assert [len(m) for m in data.measurements] == [counts["Robot1_Measurement.dat"]] * N_ROBOTS


def test_a_garbage_line_is_named_by_file_and_line(dataset):
    folder, _ = dataset
    path = folder / "Robot2_Odometry.dat"
    lines = path.read_text().splitlines(keepends=True)
    lines.insert(6, "this is not a number\n")  # line 7 of the file, after 4 header lines
    path.write_text("".join(lines))
    with pytest.raises(MrclamFileError) as e:
        load_mrclam(folder, n_robots=N_ROBOTS)
    assert e.value.path == path and e.value.line == 7
    assert f"{path}, line 7" in str(e.value) and "this is not a number" in str(e.value)


def test_a_file_cut_mid_line_is_named_with_its_last_line(dataset):
    folder, _ = dataset
    path = folder / "Robot1_Measurement.dat"
    text = path.read_text()
    cut = text[: text.rstrip("\n").rindex("\t") - 1]  # within the last row: a column lost
    path.write_text(cut)
    last = _line_count(path)
    with pytest.raises(MrclamFileError) as e:
        load_mrclam(folder, n_robots=N_ROBOTS)
    assert e.value.path == path and e.value.line == last
    assert "cut short" in str(e.value) and f"line {last}" in str(e.value)


def test_a_file_cut_within_its_last_number_warns_naming_it(dataset):
    folder, counts = dataset
    path = folder / "Robot1_Odometry.dat"
    path.write_text(path.read_text()[:-3])  # "0.000\n" -> "0.0": still three numbers
    with pytest.warns(UserWarning, match=rf"{path.name}, line {_line_count(path)}.*cut short"):
        data = load_mrclam(folder, n_robots=N_ROBOTS)
    assert len(data.odometry[0]) == counts["Robot1_Odometry.dat"]


@pytest.mark.parametrize("name", ["Robot1_Odometry.dat", "Robot2_Measurement.dat"])
def test_a_file_with_only_its_header_is_an_error_naming_it(dataset, name):
    folder, _ = dataset
    (folder / name).write_text(HEADER)
    with pytest.raises(MrclamFileError, match="only its header") as e:
        load_mrclam(folder, n_robots=N_ROBOTS)
    assert e.value.path == folder / name and str(folder / name) in str(e.value)


def test_a_non_finite_value_and_a_wrong_column_count_are_named(dataset):
    folder, _ = dataset
    path = folder / "Robot1_Groundtruth.dat"
    lines = path.read_text().splitlines(keepends=True)
    lines[5] = "100.5 nan 1.0 0.0\n"  # line 6
    path.write_text("".join(lines))
    with pytest.raises(MrclamFileError) as e:
        load_mrclam(folder, n_robots=N_ROBOTS)
    assert e.value.line == 6 and "not finite" in str(e.value)

    lines[5] = "100.5 0.1 1.0 0.0 7.0\n"  # five numbers where four belong
    path.write_text("".join(lines))
    with pytest.raises(MrclamFileError) as e:
        load_mrclam(folder, n_robots=N_ROBOTS)
    assert e.value.line == 6 and "expected 4 numbers, got 5" in str(e.value)


def test_a_whole_file_gives_no_warning(dataset):
    folder, _ = dataset
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_mrclam(folder, n_robots=N_ROBOTS)
