"""``activesense bench tracking``, reduced: Table 3.1's rows and columns, GBES only for
M <= 3, the solution quality it reports, and its files (no timing)."""

from __future__ import annotations

import csv
import json

import pytest

from activesense.launch_scripts.benches import tracking as bench


def test_default_covers_every_row_of_table_3_1():
    assert bench.MS == (2, 3, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100)
    assert tuple(bench.TABLE_3_1) == bench.MS
    # GBES is N/A beyond M = 3 in the table, as in the bench
    assert [m for m, row in bench.TABLE_3_1.items() if row[0] is not None] == [2, 3]
    assert bench.GBES_MAX_M == 3


def test_line_fit_of_an_exact_line_and_of_a_flat_one():
    fit = bench._line_fit([1.0, 2.0, 4.0, 8.0], [0.5 + 0.25 * x for x in (1.0, 2.0, 4.0, 8.0)])
    assert fit["intercept_s"] == pytest.approx(0.5)
    assert fit["slope_s_per_sensor"] == pytest.approx(0.25)
    assert fit["r2"] == pytest.approx(1.0)
    assert bench._line_fit([1.0, 2.0], [3.0, 3.0])["r2"] is None  # no variance to explain
    assert bench._line_fit([1.0], [3.0])["slope_s_per_sensor"] is None


def test_bench_writes_the_table_beside_the_dissertation_s(tmp_path):
    from activesense.launch_scripts.cli import main

    argv = ["bench", "tracking", "--ms", "2", "3", "10", "--states", "3", "--repeats", "1"]
    assert main([*argv, "--quiet", "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "tracking.json").read_text())
    rows = {r["M"]: r for r in res["rows"]}
    assert list(rows) == [2, 3, 10]
    for M, r in rows.items():
        for k in ("GDC", "GSR", "RM"):
            assert r[f"{k}_cpu_s"] > 0 and r[f"{k}_s"] > 0
            assert r[f"{k}_table_3_1_s"] == bench.TABLE_3_1[M][bench.METHODS.index(k)]
        assert (r["GBES_s"] is not None) == (M <= 3)
        assert r["GSR_over_GDC_cpu"] == pytest.approx(r["GSR_cpu_s"] / r["GDC_cpu_s"])
        assert r["table_3_1_RM_over_GSR"] == pytest.approx(
            bench.TABLE_3_1[M][3] / bench.TABLE_3_1[M][2]
        )
        # what is timed is a solver that works: GSR's mean objective not above GDC's, and
        # within 1 % of the exhaustive grid's where that runs
        assert r["GSR_obj_over_GDC_obj"] <= 1.0 + 1e-9, M
        if M <= 3:
            assert r["GSR_obj_over_GBES_obj"] <= 1.01, M
    with open(tmp_path / "tracking.csv") as f:
        table = list(csv.reader(f))
    assert tuple(table[0]) == bench.CSV_KEYS
    assert [int(r[0]) for r in table[1:]] == [2, 3, 10]
    gbes_col = table[0].index("GBES_cpu_s")
    assert table[3][gbes_col] == ""  # N/A at M = 10
    assert (tmp_path / "tracking.png").stat().st_size > 1000
