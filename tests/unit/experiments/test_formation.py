"""Section 2.5 experiment, reduced: the ordering of Figure 2.4 and the files of the command."""

import csv
import json

import numpy as np
import pytest

from activesense.experiments.formation import FormationConfig, run, summary
from activesense.launch_scripts.cli import main as cli_main


@pytest.fixture(scope="module")
def small():
    return run(FormationConfig(trials=3, steps=40, gbs_cells=30, seed=1))


def test_active_strategies_beat_keeping_the_formation(small):
    m = small.mean_trace()
    # MTF is unobservable along the line of sight: its trace stays near the initial one
    assert m["MTF"][-1] > 0.5 * m["MTF"][1]
    for s in ("RAM", "GBS", "MME", "CRM"):
        assert m[s][-1] < m["MTF"][-1] / 3, s
    # RAM and GBS track each other and are the best two
    assert m["RAM"][-1] < min(m["MME"][-1], m["CRM"][-1])
    assert abs(m["RAM"][-1] - m["GBS"][-1]) < 0.15 * m["GBS"][-1]


def test_chosen_positions_stay_in_the_disk_and_ram_rides_the_circle(small):
    cfg = small.config
    for s, pts in small.chosen.items():
        dist = np.hypot(*(pts - np.asarray(cfg.p0)).T)
        assert dist.max() <= cfg.r * (1 + 1e-9), s
    ram_dist = np.hypot(*(small.chosen["RAM"] - np.asarray(cfg.p0)).T)
    assert np.mean(np.isclose(ram_dist, cfg.r, rtol=1e-6)) > 0.8  # "touches the circle"
    assert summary(small)["RAM"]["max_abs_deviation_from_slot"] <= cfg.r * (1 + 1e-9)


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="r_frac"):
        FormationConfig(r_frac=1.5)
    with pytest.raises(ValueError, match="strategies"):
        FormationConfig(strategies=("XYZ",))


def test_command_writes_csv_png_json(tmp_path):
    out = tmp_path / "formation"
    rc = cli_main(
        ["experiment", "formation", "--trials", "2", "--steps", "10", "--gbs-cells", "12",
         "--out", str(out), "--quiet"]
    )  # fmt: skip
    assert rc == 0
    with open(out / "mean_trace.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["time_s", "RAM", "GBS", "MME", "CRM", "MTF"]
    assert len(rows) == 12
    assert float(rows[-1][5]) > float(rows[-1][1])  # MTF above RAM at the end
    summ = json.loads((out / "summary.json").read_text())
    assert summ["config"]["trials"] == 2
    for name in ("fig_2_4_mean_trace.png", "fig_2_5_trajectories.png", "trajectories.csv"):
        assert (out / name).stat().st_size > 1000
