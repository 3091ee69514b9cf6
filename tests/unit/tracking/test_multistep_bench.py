"""``activesense bench multistep``, reduced: it runs and writes what it reports (no timing)."""

from __future__ import annotations

import json
import math


def test_bench_writes_rows_and_exponents(tmp_path):
    from activesense.launch_scripts.cli import main

    argv = ["bench", "multistep", "--ks", "2", "4", "--repeats", "1", "--dense-repeats", "1"]
    assert main([*argv, "--starts", "2", "--quiet", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "bench_multistep.json").read_text())
    assert [r["K"] for r in result["rows"]] == [2, 4]
    for r in result["rows"]:
        assert r["sweeps_run"] >= 2  # at least one sweep per start
        assert r["plan_cpu_ms"] > 0 and r["dense_cpu_ms"] > 0
        assert math.isfinite(r["objective"]) and r["objective"] > 0
    assert math.isfinite(result["exponent_plan"]) and math.isfinite(result["exponent_per_sweep"])
    assert (tmp_path / "bench_multistep.png").stat().st_size > 1000
