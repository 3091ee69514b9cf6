"""cl-qr experiment (Tables 5.2-5.3, Figures 5.1-5.3) at small N.

Every method factors H^T H to round-off with rank 3(N-1); the block kernel and the generic
sparse path give the same R (up to row signs) as LAPACK's geqp3 on the dense H; the trial
counts follow the cell budget; the not-run cells carry the fit's estimate; the Figure 5.1
patterns are those of the block structure of Eq. (5.6), built here entry by entry.
(tests/unit/cl/test_qr.py holds the two MH-QR paths to each other on many more matrices.)
"""

import json
import math

import numpy as np
import pytest
import scipy.linalg as sla

from activesense.experiments.cl_qr import (
    DEFAULT_NS,
    DISSERTATION_TABLES,
    CLQRConfig,
    Row,
    factor,
    faster_check,
    random_problem,
    run_cl_qr,
    sparsity_patterns,
    suitesparse_available,
)


def test_small_tables():
    out = run_cl_qr(CLQRConfig(ns=(3, 6), trials=3))
    methods = {r.method for r in out["rows"]}
    assert {"modified", "modified-generic", "standard", "lapack"} <= methods
    assert ("suitesparse" in methods) == suitesparse_available()
    assert ("suitesparse" in out["skipped"]) != suitesparse_available()
    for r in out["rows"]:
        assert r.ranks == (3 * (r.N - 1),)
        assert r.frob_mean < 1e-11 * r.N**2 and r.frob_median <= 3 * r.frob_mean
        assert r.mean_cpu_s > 0 and r.median_cpu_s > 0 and r.median_wall_s > 0
        assert r.trials == 3  # 15 CPU s per cell is far from binding at N <= 6
    assert out["fits"] == {}  # fits need N >= 20
    assert out["not_run"] == []
    chk = out["modified_faster_than_suitesparse"]
    assert (chk["holds"] is None) == (not suitesparse_available())


def test_the_cell_budget_stops_a_cell_after_one_trial():
    out = run_cl_qr(
        CLQRConfig(ns=(4,), methods=("modified", "standard"), trials=50, cell_budget=1e-12)
    )
    assert [r.trials for r in out["rows"]] == [1, 1]


def test_not_run_cells_carry_the_fit_s_estimate():
    out = run_cl_qr(
        CLQRConfig(
            ns=(20, 30, 40, 50),
            methods=("modified", "lapack"),
            trials=2,
            max_n={"lapack": 30},
        )
    )
    assert {(r.N, r.method) for r in out["rows"] if r.method == "lapack"} == {
        (20, "lapack"),
        (30, "lapack"),
    }
    pts = {r.N: r.mean_cpu_s for r in out["rows"] if r.method == "lapack"}
    # two points: the line through them, in closed form
    slope = math.log(pts[30] / pts[20]) / math.log(30 / 20)
    cells = {c.N: c for c in out["not_run"]}
    assert set(cells) == {40, 50} and all(c.method == "lapack" for c in cells.values())
    for N, c in cells.items():
        assert c.estimate_s == pytest.approx(pts[30] * (N / 30) ** slope, rel=1e-9)
        assert c.text.startswith("not run (est. ") and c.text.endswith(" s)")
    assert out["fits"]["lapack"]["slope"] == pytest.approx(slope, rel=1e-9)


@pytest.mark.parametrize("N", [3, 7, 20])
def test_block_kernel_and_generic_path_give_lapack_s_R(N):
    """Same rank, |diag R| and pivots as geqp3 on the dense H (an independent implementation
    of the same Businger-Golub pivoting), R equal up to row signs, R^T R = H^T H. The last
    pivot of the rank is a tie here (two columns whose residuals are opposite, by translation
    invariance), which round-off breaks either way: from the first differing pivot on only
    |diag R| and R^T R are compared."""
    H, Hb = random_problem(N, np.random.default_rng(N))
    Hd = H.toarray()
    assert np.array_equal(Hb.toarray(), Hd)
    R0, p0 = sla.qr(Hd, mode="r", pivoting=True)
    k = 3 * (N - 1)
    scale = np.abs(R0).max()
    d0 = np.abs(np.diag(R0))
    assert d0[k - 1] > 1e6 * d0[k]  # the numerical rank is 3(N-1), unambiguous
    for method in ("modified", "modified-generic"):
        f = factor(method, H, Hb)
        assert f.rank == k
        d = np.abs(np.diag(f.R[:, :k]))
        assert np.allclose(d, d0[:k], rtol=0, atol=1e-10 * scale)
        diff = np.flatnonzero(f.perm[:k] != p0[:k])
        i = int(diff[0]) if len(diff) else k
        assert i >= k - 1, (method, i)  # only the tied last pivot may differ
        sign = np.sign(np.diag(f.R[:i, :i])) * np.sign(np.diag(R0[:i, :i]))
        Rp = np.zeros((k, Hd.shape[1]))
        R0p = np.zeros((k, Hd.shape[1]))
        Rp[:, f.perm] = f.R  # columns back in H's order
        R0p[:, p0] = R0[:k]
        assert np.allclose(Rp[:i], sign[:, None] * R0p[:i], rtol=0, atol=1e-10 * scale)
        assert np.allclose(Rp.T @ Rp, Hd.T @ Hd, rtol=0, atol=1e-10 * scale**2)
        assert f.cpu_s >= 0 and f.wall_s > 0


def test_factor_names_the_missing_form_and_the_bad_method():
    H, Hb = random_problem(3, np.random.default_rng(0))
    with pytest.raises(ValueError, match="pass Hb"):
        factor("modified", H)
    with pytest.raises(ValueError, match="pass H"):
        factor("standard", None, Hb)
    with pytest.raises(ValueError, match="'nope'"):
        factor("nope", H, Hb)


def _row(N, method, t):
    return Row(N, method, t, t, t, 0.0, 0.0, (3 * (N - 1),), 1)


def test_faster_check():
    rows = [_row(3, "modified", 1.0), _row(3, "suitesparse", 2.0)]
    rows += [_row(5, "modified", 3.0), _row(5, "suitesparse", 2.0), _row(7, "modified", 1.0)]
    chk = faster_check(rows)
    assert chk["holds"] is False and chk["slower_at"] == [5]
    assert [p["N"] for p in chk["per_N"]] == [3, 5]
    assert chk["per_N"][0]["ratio_mean"] == 2.0
    assert faster_check(rows[:2])["holds"] is True
    assert faster_check([_row(3, "modified", 1.0)])["holds"] is None


def test_sparsity_patterns_follow_eq_5_6():
    """Figure 5.1, N = 11: H's pattern from the blocks of Eqs. (5.4)-(5.6) laid out here entry
    by entry; H^T H's is dense but for the heading-heading entries of two different robots
    (no row holds the headings of two robots: only the observer's bearing row has one)."""
    N = 11
    H_nz, HtH_nz = sparsity_patterns(N, seed=3)
    expect = np.zeros((2 * N * (N - 1), 3 * N), dtype=bool)
    row = 0
    for i in range(N):  # Eq. (5.6): rows of (i, j) then (j, i), for i < j, grouped by i
        for j in range(i + 1, N):
            for obs, tgt in ((i, j), (j, i)):
                # range row: x, y of both robots (Psi, Upsilon of Eqs. 5.4-5.5, first rows)
                expect[row, [3 * obs, 3 * obs + 1, 3 * tgt, 3 * tgt + 1]] = True
                # bearing row: x, y, phi of the observer (-1), x, y of the target
                expect[row + 1, [3 * obs, 3 * obs + 1, 3 * obs + 2, 3 * tgt, 3 * tgt + 1]] = True
                row += 2
    assert np.array_equal(H_nz, expect)
    assert H_nz.sum() == 9 * N * (N - 1)  # at most 9 non-zeros per pair (Section 5.3.2)
    heading = np.zeros((3 * N, 3 * N), dtype=bool)
    heading[2::3, 2::3] = True
    np.fill_diagonal(heading, False)
    assert np.array_equal(HtH_nz, ~heading)
    assert HtH_nz.sum() == (3 * N) ** 2 - N * (N - 1)


def test_dissertation_tables_cover_every_default_N():
    assert sorted(DISSERTATION_TABLES) == list(DEFAULT_NS)
    assert len(DEFAULT_NS) == 22 and DEFAULT_NS[-1] == 1000
    assert all(math.isnan(DISSERTATION_TABLES[N][0]) == (N > 500) for N in DEFAULT_NS)


@pytest.mark.parametrize(
    ("kwargs", "text"),
    [
        ({"ns": (1, 3)}, "ns"),
        ({"methods": ("modified", "nope")}, "'nope'"),
        ({"trials": 0}, "trials"),
        ({"cell_budget": float("nan")}, "cell_budget"),
        ({"max_n": {"nope": 3}}, "nope"),
        ({"max_n": {"lapack": 0}}, "lapack"),
        ({"seed": -1}, "seed"),
    ],
)
def test_config_names_the_bad_value(kwargs, text):
    with pytest.raises(ValueError, match=text):
        CLQRConfig(**kwargs)


def test_command_writes_tables_figures_and_json(tmp_path):
    from activesense.launch_scripts.cli import main

    out = tmp_path / "cl-qr"
    argv = ["experiment", "cl-qr", "--ns", "3,4", "--trials", "2", "--max-standard", "3"]
    rc = main([*argv, "--quiet", "--out", str(out)])
    assert rc == 0
    for name in (
        "cl_qr.csv",
        "cl_qr_tables.csv",
        "cl_qr.json",
        "cl_qr_runtime.png",
        "cl_qr_error.png",
        "cl_qr_sparsity.png",
    ):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "cl_qr.json").read_text())
    assert {r["N"] for r in summary["rows"]} == {3, 4}
    assert all(r["ranks"] == [3 * (r["N"] - 1)] for r in summary["rows"])
    assert {"modified", "modified-generic"} <= {r["method"] for r in summary["rows"]}
    assert (4, "standard") not in {(r["N"], r["method"]) for r in summary["rows"]}
    assert summary["not_run"] == [
        {"N": 4, "method": "standard", "estimate_s": None, "text": "not run (no fit)"}
    ]
    assert "process CPU" in summary["timer"]
    assert summary["figure_5_1"]["H_nnz"] == 9 * 11 * 10
    assert "modified_faster_than_suitesparse" in summary
    assert "not run (no fit)" in (out / "cl_qr_tables.csv").read_text()


def test_command_refuses_a_team_of_one(tmp_path, capsys):
    from activesense.launch_scripts.cli import main

    out = tmp_path / "x"
    assert main(["experiment", "cl-qr", "--ns", "1,3", "--out", str(out)]) == 2
    assert "--ns" in capsys.readouterr().err
    assert not out.exists()
