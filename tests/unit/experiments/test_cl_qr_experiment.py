"""cl-qr experiment at small N: every method factors H^T H to round-off with rank 3(N-1)."""

import numpy as np

from activesense.experiments.cl_qr import run_cl_qr, suitesparse_available


def test_small_tables():
    out = run_cl_qr(ns=(3, 6), methods=("modified", "standard", "suitesparse", "lapack"), trials=2)
    methods = {r.method for r in out["rows"]}
    assert {"modified", "standard", "lapack"} <= methods
    assert ("suitesparse" in methods) == suitesparse_available()
    for r in out["rows"]:
        assert r.rank == 3 * (r.N - 1)
        assert r.frob < 1e-11 * r.N**2
        assert r.median_s > 0 and r.trials == 2
    assert set(out["fits"]) == set()  # fits need N >= 20
    assert np.isfinite([r.frob for r in out["rows"]]).all()


def test_command_writes_tables_figures_and_json(tmp_path):
    import json

    from activesense.launch_scripts.cli import main

    out = tmp_path / "cl-qr"
    rc = main(["experiment", "cl-qr", "--ns", "3,4", "--trials", "1", "--quiet", "--out", str(out)])
    assert rc == 0
    for name in (
        "cl_qr.csv",
        "cl_qr_tables.csv",
        "cl_qr.json",
        "cl_qr_runtime.png",
        "cl_qr_error.png",
    ):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "cl_qr.json").read_text())
    assert {r["N"] for r in summary["rows"]} == {3, 4}
    assert all(r["rank"] == 3 * (r["N"] - 1) for r in summary["rows"])
