"""The MR.CLAM noise fit recovers known noise from synthetic runs; NEES against closed forms.

Synthetic data, no dataset needed. Tolerances are sampling errors: the standard error of a
fitted sigma from n Gaussian samples is about sigma / sqrt(2 n) (a little more under a gate);
the checks allow 4 of them.
"""

import math

import numpy as np
import pytest

from activesense.datasets.mrclam import AlignedRun, sub_run
from activesense.datasets.mrclam_noise import (
    OdometryCalibration,
    calibrated,
    fit_calibration,
    fit_correlated,
    fit_linear,
    fit_noise,
    fit_scale,
    measurement_residuals,
    odometry_windows,
)
from activesense.experiments.mrclam import MrclamConfig, pose_nees, run_filter


def _tol(sigma: float, n: int, k: float = 4.0) -> float:
    return k * sigma / math.sqrt(2 * n) * 1.1  # 1.1: efficiency lost to the 0.999 gate


@pytest.mark.parametrize("sigma", [0.02, 0.5, 3.0])
def test_fit_scale_recovers_sigma_with_variance_factors(sigma):
    rng = np.random.default_rng(1)
    n = 20000
    S = rng.uniform(0.1, 4.0, n)
    e = rng.normal(0.0, sigma * np.sqrt(S))
    fit = fit_scale(e, S)
    assert abs(fit.sigma - sigma) < _tol(sigma, n)
    assert fit.n == n and fit.inliers > 0.99 * n


def test_fit_scale_ignores_gross_outliers():
    rng = np.random.default_rng(2)
    n = 20000
    e = rng.normal(0.0, 0.1, n)
    bad = rng.choice(n, n // 50, replace=False)  # 2% misidentified: off by metres
    e[bad] = rng.uniform(1.0, 5.0, len(bad)) * rng.choice([-1, 1], len(bad))
    fit = fit_scale(e)
    assert abs(fit.sigma - 0.1) < _tol(0.1, n)
    assert fit.inliers < n - len(bad) + 30
    assert np.std(e) > 3 * 0.1  # the plain std would be far off: the gate matters


def test_fit_scale_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        fit_scale([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="S finite and > 0"):
        fit_scale([1.0, 2.0], [1.0, 0.0])
    with pytest.raises(ValueError, match="gate_prob"):
        fit_scale([1.0, 2.0, 3.0], gate_prob=1.0)


def test_fit_correlated_closed_form_of_group_offsets():
    """Residuals e = u_g + w: a group offset u_g ~ N(0, su^2) shared by the m residuals of a
    group, plus white w ~ N(0, sw^2). The group mean has variance su^2 + sw^2 / m, so the
    effective sigma (n ebar^2 on average) is sqrt(sw^2 + m su^2)."""
    rng = np.random.default_rng(3)
    G, m, su, sw = 4000, 8, 0.05, 0.1
    groups = np.repeat(np.arange(G), m)
    e = rng.normal(0.0, su, G)[groups] + rng.normal(0.0, sw, G * m)
    fit = fit_correlated(e, groups)
    want = math.sqrt(sw**2 + m * su**2)
    assert abs(fit.sigma - want) < _tol(want, G)
    assert abs(fit.sigma_white - math.hypot(su, sw)) < _tol(math.hypot(su, sw), G * m)
    assert fit.groups == G


def test_fit_correlated_equals_white_without_correlation():
    rng = np.random.default_rng(4)
    G, m = 4000, 5
    groups = np.repeat(np.arange(G), m)
    e = rng.normal(0.0, 0.2, G * m)
    fit = fit_correlated(e, groups)
    assert abs(fit.sigma - 0.2) < _tol(0.2, G)


def _synthetic_run(
    sv, sw, sr, sb, T=3001, N=3, dt=0.1, seed=5, scale_v=1.0, scale_w=1.0, bias_w=0.0, stops=False,
    lm_scale=1.0,
):  # fmt: skip
    """Robots driven by commands over two pieces per step; the truth integrates command plus
    white noise of std (sv, sw) per piece (the filter's model, Eq. 5.1); range-bearing
    measurements of the others and of landmarks with white noise (sr, sb).

    With a miscalibrated odometry the truth integrates ``scale_v v`` and
    ``scale_w omega + bias_w`` instead (scalars or one per robot); with ``stops`` every robot
    is commanded (0, 0) and stands still (no noise) on 10 steps of every 50; the landmark
    measurements' noise is ``lm_scale`` times the robot-to-robot one."""
    scale_v, scale_w, bias_w = (np.broadcast_to(x, (N,)) for x in (scale_v, scale_w, bias_w))
    rng = np.random.default_rng(seed)
    landmarks = rng.uniform(-5, 5, (6, 2))
    truth = np.zeros((T, N, 3))
    truth[0, :, :2] = rng.uniform(-2, 2, (N, 2))
    segments = [[np.zeros((0, 3)) for _ in range(N)]]
    for k in range(1, T):
        row = []
        for i in range(N):
            d = np.array([0.03, dt - 0.03])
            v = 0.2 + 0.1 * np.sin(0.01 * k + i) + np.zeros(2)
            w = 0.3 * np.sin(0.005 * k + 2 * i) + np.array([0.0, 0.05])
            x, y, th = truth[k - 1, i]
            if stops and k % 50 < 10:
                truth[k, i] = x, y, th
                row.append(np.c_[np.zeros(2), np.zeros(2), d])
                continue
            for j in range(2):
                vt = scale_v[i] * v[j] + rng.normal(0, sv)
                wt = scale_w[i] * w[j] + bias_w[i] + rng.normal(0, sw)
                x, y, th = x + vt * d[j] * np.cos(th), y + vt * d[j] * np.sin(th), th + wt * d[j]
            truth[k, i] = x, y, th
            row.append(np.c_[v, w, d])
        segments.append(row)
    truth[..., 2] = np.angle(np.exp(1j * truth[..., 2]))
    rel, lm = [np.zeros((0, 4))], [np.zeros((0, 4))]
    for k in range(1, T):
        r, m_ = [], []
        for o in range(N):
            p = truth[k, o]
            for s in range(N):
                if s != o:
                    q = truth[k, s, :2]
                    r.append([o, s, *_rb(p, q, sr, sb, rng)])
            for j in rng.choice(len(landmarks), 2, replace=False):
                m_.append([o, j, *_rb(p, landmarks[j], lm_scale * sr, lm_scale * sb, rng)])
        rel.append(np.array(r))
        lm.append(np.array(m_))
    return AlignedRun(
        times=100.0 + dt * np.arange(T),
        truth=truth,
        segments=segments,
        rel=rel,
        lm=lm,
        landmarks=landmarks,
    )


def _rb(p, q, sr, sb, rng):
    dx, dy = q[0] - p[0], q[1] - p[1]
    b = np.arctan2(dy, dx) - p[2] + rng.normal(0, sb)
    return np.hypot(dx, dy) + rng.normal(0, sr), np.angle(np.exp(1j * b))


@pytest.fixture(scope="module")
def synthetic():
    return _synthetic_run(0.05, 0.1, 0.15, 0.02)


@pytest.mark.parametrize("horizon_s", [0.1, 1.0])
def test_fit_noise_recovers_the_sigmas_of_a_synthetic_run(synthetic, horizon_s):
    """White noise of the filter's model: the fit gives it back on any horizon (the horizon
    changes the estimate only when the errors are correlated in time)."""
    fit = fit_noise(synthetic, (0.0, 300.0), horizon_s=horizon_s)
    steps = round(horizon_s / 0.1)
    n_win = 3 * (3000 // steps)
    assert fit.counts["odometry_windows"] == n_win
    assert abs(fit.sigma_v[0] - 0.05) < _tol(0.05, n_win)
    assert abs(fit.sigma_w[0] - 0.1) < _tol(0.1, n_win)
    n_meas = fit.counts["residuals"]
    assert n_meas == 3000 * 3 * 4  # 2 robots + 2 landmarks per observer and step
    # groups (observer, subject, window): about n / steps of them on the long horizon, for
    # each kind (robots, landmarks: half of the measurements each)
    n_grp = n_meas // 2 // max(1, steps)
    for r, b in ((fit.sigma_range, fit.sigma_bearing),
                 (fit.sigma_range_landmark, fit.sigma_bearing_landmark)):  # fmt: skip
        assert abs(r[0] - 0.15) < _tol(0.15, n_grp)
        assert abs(b[0] - 0.02) < _tol(0.02, n_grp)
    assert abs(fit.sigma_range_white[0] - 0.15) < _tol(0.15, n_meas // 2)


def test_fit_noise_per_robot_recovers_each_robots_sigma():
    runs = [
        _synthetic_run(s, 0.1, 0.15, 0.02, T=1501, seed=10 + j) for j, s in enumerate((0.03, 0.09))
    ]
    # robot 0 of the first run, robot 1 of the second: two noise levels in one run
    r0, r1 = runs
    merged = AlignedRun(
        times=r0.times,
        truth=np.concatenate([r0.truth[:, :1], r1.truth[:, 1:2]], axis=1),
        segments=[[a[0], b[1]] for a, b in zip(r0.segments, r1.segments, strict=True)],
        rel=[np.zeros((0, 4))] * len(r0.times),
        lm=[
            np.r_[a[a[:, 0] == 0], b[b[:, 0] == 1]] if len(a) else a
            for a, b in zip(r0.lm, r1.lm, strict=True)
        ],
        landmarks=r0.landmarks,
    )
    fit = fit_noise(merged, (0.0, 150.0), horizon_s=0.1, pooled=False)
    n = 1500
    assert abs(fit.sigma_v[0] - 0.03) < _tol(0.03, n)
    assert abs(fit.sigma_v[1] - 0.09) < _tol(0.09, n)
    pooled = fit_noise(merged, (0.0, 150.0), horizon_s=0.1, pooled=True)
    assert fit.sigma_v[0] < pooled.sigma_v[0] < fit.sigma_v[1]
    assert len(set(pooled.sigma_v)) == 1


def test_odometry_windows_of_exact_commands_are_zero(synthetic):
    """A run whose truth is its commands integrated (noise 0) has zero errors."""
    run = _synthetic_run(0.0, 0.0, 0.1, 0.01, T=201)
    w = odometry_windows(run, 1, 10, 0, 200)
    assert len(w.e_v) == 20
    np.testing.assert_allclose(w.S, 10 * (0.03**2 + 0.07**2))
    assert np.max(np.abs(w.e_w)) < 1e-12
    assert np.max(np.abs(w.e_v)) < 1e-4  # the mid-heading projection of a curved step


def test_residuals_are_zero_without_noise():
    run = _synthetic_run(0.01, 0.01, 0.0, 0.0, T=51)
    res = measurement_residuals(run, 0, 50)
    assert len(res.e_r) == 50 * 3 * 4
    assert np.max(np.abs(res.e_r)) < 1e-12 and np.max(np.abs(res.e_b)) < 1e-12
    assert set(res.subject[res.subject >= 3] - 3) <= set(range(6))  # landmarks after robots


def test_fit_noise_validates():
    run = _synthetic_run(0.05, 0.1, 0.15, 0.02, T=101)
    with pytest.raises(ValueError, match="train"):
        fit_noise(run, (5.0, 2.0))
    with pytest.raises(ValueError, match="horizon_s"):
        fit_noise(run, (0.0, 5.0), horizon_s=0.0)
    with pytest.raises(ValueError, match="fewer than 2 odometry windows"):
        fit_noise(run, (0.0, 5.0), horizon_s=6.0, calibrate=False)
    with pytest.raises(ValueError, match="robot 0: fewer than 4 odometry windows"):
        fit_noise(run, (0.0, 5.0), horizon_s=6.0)


def test_pose_nees_closed_forms():
    # diagonal covariance: sum of squared errors over variances
    e = np.array([0.3, -0.4, 0.05])
    P = np.diag([0.09, 0.04, 0.01])
    assert pose_nees(e, P) == pytest.approx(1.0 + 4.0 + 0.25, rel=1e-12)
    # a rotated covariance: e along an eigenvector of eigenvalue lam gives |e|^2 / lam
    c, s = math.cos(0.7), math.sin(0.7)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    P = R @ np.diag([4.0, 0.25, 1.0]) @ R.T
    e = 0.5 * R[:, 1]
    assert pose_nees(e, P) == pytest.approx(0.25 / 0.25, rel=1e-12)
    # batched shapes
    es = np.stack([e, 2 * e])
    np.testing.assert_allclose(pose_nees(es, np.stack([P, P])), [1.0, 4.0], rtol=1e-12)


def test_pose_nees_of_consistent_errors_averages_3():
    rng = np.random.default_rng(6)
    A = rng.normal(size=(3, 3))
    P = A @ A.T + 0.1 * np.eye(3)
    n = 40000
    e = rng.multivariate_normal(np.zeros(3), P, n)
    nees = pose_nees(e, np.broadcast_to(P, (n, 3, 3)))
    assert abs(nees.mean() - 3.0) < 4 * math.sqrt(6.0 / n)  # chi2_3: variance 6


def test_per_robot_config_equal_to_scalar_gives_the_same_filter():
    run = _synthetic_run(0.05, 0.1, 0.15, 0.02, T=41)
    a = run_filter(run, MrclamConfig(0.05, 0.1, 0.15, 0.02), "cl-landmarks")
    per_robot = MrclamConfig((0.05,) * 3, (0.1,) * 3, (0.15,) * 3, (0.02,) * 3)
    b = run_filter(run, per_robot, "cl-landmarks")
    np.testing.assert_array_equal(a["x"], b["x"])
    np.testing.assert_array_equal(a["P"], b["P"])
    odo = run_filter(run, MrclamConfig(0.05, 0.1, 0.15, 0.02), "odometry")
    c = run_filter(run, MrclamConfig((0.05, 0.05, 0.5), 0.1, 0.15, 0.02), "odometry")
    np.testing.assert_array_equal(c["P"][:, :2], odo["P"][:, :2])  # robots 0, 1 unchanged
    assert np.trace(c["P"][-1, 2, :2, :2]) > 10 * np.trace(odo["P"][-1, 2, :2, :2])


def test_config_per_robot_validation():
    with pytest.raises(ValueError, match="sigma_range"):
        MrclamConfig(sigma_range=(0.1, -0.1))
    with pytest.raises(ValueError, match="expected 1 or 3"):
        MrclamConfig(sigma_v=(0.1, 0.2)).per_robot("sigma_v", 3)


def test_sub_run_starts_at_its_first_step():
    run = _synthetic_run(0.05, 0.1, 0.15, 0.02, T=31)
    s = sub_run(run, 10, 20)
    assert len(s.times) == 11 and s.times[0] == run.times[10]
    np.testing.assert_array_equal(s.truth, run.truth[10:21])
    assert s.segments[1] is run.segments[11] and len(s.segments[0][0]) == 0
    assert len(s.rel[0]) == 0 and s.lm[5] is run.lm[15]
    with pytest.raises(ValueError, match="k0"):
        sub_run(run, 20, 10)


# -- odometry calibration -------------------------------------------------------------------


def test_fit_linear_without_gate_is_the_closed_form():
    """Weighted least squares against the normal equations, solved independently:
    beta = (X^T W X)^{-1} X^T W y, sigma^2 = r^T W r / (n - p), cov = sigma^2 (X^T W X)^{-1}."""
    rng = np.random.default_rng(20)
    n = 200
    X = np.c_[rng.uniform(0.5, 2.0, n), rng.uniform(0.0, 1.0, n)]
    S = rng.uniform(0.2, 3.0, n)
    y = X @ [0.93, -0.02] + rng.normal(0.0, 0.05 * np.sqrt(S))
    fit = fit_linear(y, X, S, gate_prob=None)
    W = np.diag(1.0 / S)
    M = X.T @ W @ X
    beta = np.linalg.solve(M, X.T @ W @ y)
    r = y - X @ beta
    s2 = float(r @ W @ r) / (n - 2)
    np.testing.assert_allclose(fit.coef, beta, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(fit.se, np.sqrt(np.diag(s2 * np.linalg.inv(M))), rtol=1e-10)
    assert fit.sigma == pytest.approx(math.sqrt(s2), rel=1e-12)
    assert fit.inliers == fit.n == n


def test_fit_linear_gate_drops_gross_outliers():
    rng = np.random.default_rng(21)
    n = 2000
    x = rng.uniform(0.5, 2.0, n)
    y = 0.95 * x + rng.normal(0.0, 0.01, n)
    bad = rng.choice(n, 40, replace=False)
    y[bad] += rng.uniform(0.5, 2.0, 40)  # a ground-truth glitch: far off, one-sided
    fit = fit_linear(y, x, gate_prob=0.999)
    assert abs(fit.coef[0] - 0.95) < 4 * fit.se[0]
    assert fit.inliers <= n - 40
    plain = fit_linear(y, x, gate_prob=None)
    assert abs(plain.coef[0] - 0.95) > 10 * fit.se[0]  # without the gate it is pulled off


def test_fit_linear_gate_that_would_leave_too_few_is_not_applied():
    """3 samples, 1 coefficient: a gate dropping any leaves fewer than p + 2 = 3; the fit is
    then the ungated one, and says so (all inliers)."""
    gated = fit_linear([0.0, 0.1, 1.0], [1.0, 1.0, 1.0], gate_prob=0.5)
    plain = fit_linear([0.0, 0.1, 1.0], [1.0, 1.0, 1.0], gate_prob=None)
    assert gated.inliers == 3
    np.testing.assert_allclose([gated.coef[0], gated.se[0]], [plain.coef[0], plain.se[0]])
    assert plain.coef[0] == pytest.approx(1.1 / 3)


def test_fit_linear_rejects_bad_input():
    with pytest.raises(ValueError, match="rank deficient"):
        fit_linear([1.0, 2.0, 3.0, 4.0], np.c_[[1.0, 2, 3, 4], [2.0, 4, 6, 8]])
    with pytest.raises(ValueError, match="at least 3 samples"):
        fit_linear([1.0, 2.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="S must be > 0"):
        fit_linear([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [1.0, 0.0, 1.0])


SCALE_V, SCALE_W, BIAS_W = (0.93, 1.0, 1.06), (0.95, 1.04, 1.0), (0.02, -0.03, 0.0)


@pytest.fixture(scope="module")
def miscalibrated():
    return _synthetic_run(
        0.05, 0.1, 0.15, 0.02, T=3001, seed=30, scale_v=SCALE_V, scale_w=SCALE_W, bias_w=BIAS_W,
        stops=True,
    )  # fmt: skip


def test_fit_calibration_recovers_known_scale_and_bias(miscalibrated):
    """Per robot: the fitted (a, b, c) are within 4 standard errors of the truth's, and the
    standard errors are those of the sampling (about the spread of independent runs)."""
    cal = fit_calibration(miscalibrated, (0.0, 300.0), horizon_s=1.0)
    for i in range(3):
        assert abs(cal.scale_v[i] - SCALE_V[i]) < 4 * cal.se_scale_v[i], i
        assert abs(cal.scale_w[i] - SCALE_W[i]) < 4 * cal.se_scale_w[i], i
        assert abs(cal.bias_w[i] - BIAS_W[i]) < 4 * cal.se_bias_w[i], i
        assert cal.windows[i] >= 290  # 300 windows, a gate of 0.999
    # the standard errors are small enough to tell the scales apart (the test can fail)
    assert max(cal.se_scale_v) < 0.01 and max(cal.se_bias_w) < 0.01
    # and they are sampling errors: the fits of 8 independent runs scatter by about them
    fits = [
        fit_calibration(
            _synthetic_run(
                0.05, 0.1, 0.0, 0.0, T=601, N=1, seed=40 + j, scale_v=0.93, scale_w=0.95,
                bias_w=0.02, stops=True,
            ),
            (0.0, 60.0),
            horizon_s=1.0,
        )
        for j in range(8)
    ]  # fmt: skip
    a = np.array([f.scale_v[0] for f in fits])
    se = np.mean([f.se_scale_v[0] for f in fits])
    assert 0.4 * se < np.std(a, ddof=1) < 2.5 * se  # chi2(7) / 7 in (0.17, 2.3) at 99.9 %


def test_calibrated_commands_of_an_exact_run_have_zero_error():
    """The truth integrates the miscalibrated commands exactly (no noise): calibrating with
    the true (a, b, c) removes the odometry error; stationary pieces stay stationary."""
    run = _synthetic_run(
        0.0, 0.0, 0.1, 0.01, T=201, seed=31, scale_v=SCALE_V, scale_w=SCALE_W, bias_w=BIAS_W,
        stops=True,
    )  # fmt: skip
    raw = odometry_windows(run, 0, 10, 0, 200)
    cal = calibrated(run, OdometryCalibration(SCALE_V, SCALE_W, BIAS_W))
    for i in range(3):
        w = odometry_windows(cal, i, 10, 0, 200)
        assert np.max(np.abs(w.e_w)) < 1e-12
        assert np.max(np.abs(w.e_v)) < 1e-4  # the mid-heading projection of a curved step
    assert np.max(np.abs(raw.e_v)) > 1e-2  # uncalibrated, robot 0 drifts
    # stationary pieces (k % 50 < 10) are left at (0, 0); the input run is untouched
    assert np.all(cal.segments[50][0][:, :2] == 0.0)
    assert np.all(cal.segments[60][0][:, 0] == SCALE_V[0] * run.segments[60][0][:, 0])
    assert run.segments[60][1][0, 1] != cal.segments[60][1][0, 1]
    fitted = fit_calibration(run, (0.0, 20.0), horizon_s=1.0, gate_prob=None)
    np.testing.assert_allclose(fitted.scale_w, SCALE_W, atol=1e-9)
    np.testing.assert_allclose(fitted.bias_w, BIAS_W, atol=1e-9)
    np.testing.assert_allclose(fitted.scale_v, SCALE_V, atol=1e-4)


def test_fit_noise_after_calibration_recovers_the_white_sigmas():
    """A speed-scale error inflates the white fit; after the calibration it is gone. (No
    stops here: a stationary piece has no noise in the synthetic truth, but the filter's
    model, and so the fit, gives every piece its noise.)"""
    run = _synthetic_run(
        0.05, 0.1, 0.15, 0.02, T=3001, seed=32, scale_v=SCALE_V, scale_w=SCALE_W, bias_w=BIAS_W
    )
    fit = fit_noise(run, (0.0, 300.0), horizon_s=1.0)
    raw = fit_noise(run, (0.0, 300.0), horizon_s=1.0, calibrate=False)
    n = fit.counts["odometry_windows"]
    assert abs(fit.sigma_v[0] - 0.05) < _tol(0.05, n)
    assert abs(fit.sigma_w[0] - 0.1) < _tol(0.1, n)
    assert raw.sigma_v[0] > 0.05 + 3 * _tol(0.05, n)
    assert raw.calibration is None and fit.calibration is not None
    assert fit.as_dict()["calibration"]["scale_v"] == list(fit.calibration.scale_v)


def test_calibration_validation_and_rows():
    c = OdometryCalibration((0.9, 1.1), (1.0, 0.95), (0.01, -0.02))
    assert OdometryCalibration.from_rows(c.rows()) == c
    with pytest.raises(ValueError, match="scale_v"):
        OdometryCalibration((0.0,), (1.0,), (0.0,))
    with pytest.raises(ValueError, match="one length"):
        OdometryCalibration((1.0,), (1.0, 1.0), (0.0,))
    with pytest.raises(ValueError, match="rows"):
        OdometryCalibration.from_rows([[1.0, 1.0]])
    run = _synthetic_run(0.01, 0.01, 0.1, 0.01, T=21)
    with pytest.raises(ValueError, match="2 robots, the run 3"):
        calibrated(run, c)
    assert calibrated(run, None) is run


def test_choose_horizon_picks_the_worst_mode_closest_to_3():
    """The rule recomputed from its own table; a horizon too long for the training part is
    left out; the evaluation part is not looked at (a run cut at the training part's end
    gives the same choice)."""
    from activesense.datasets.mrclam import sub_run
    from activesense.experiments.mrclam import choose_horizon

    run = _synthetic_run(0.05, 0.1, 0.15, 0.02, T=801, seed=33, scale_v=0.95)
    best, table = choose_horizon(run, (0.0, 40.0), candidates=(0.5, 2.0, 500.0))
    assert set(table) == {0.5, 2.0}
    assert all(set(t) == {"odometry", "cl-robots", "cl-landmarks"} for t in table.values())
    worst = {h: max(abs(math.log(v / 3.0)) for v in t.values()) for h, t in table.items()}
    assert best == min(worst, key=worst.__getitem__)
    again, table2 = choose_horizon(sub_run(run, 0, 400), (0.0, 40.0), candidates=(0.5, 2.0))
    assert again == best and table2 == table
    with pytest.raises(ValueError, match="no candidate horizon"):
        choose_horizon(run, (0.0, 40.0), candidates=(500.0,))


def test_fit_noise_fits_landmark_and_robot_measurements_each_on_their_own():
    """Landmark measurements 2.5 times noisier than the robot-to-robot ones: each kind's
    sigmas come back from its own residuals (a pooled fit would give neither)."""
    run = _synthetic_run(0.05, 0.1, 0.1, 0.01, T=1501, lm_scale=2.5)
    fit = fit_noise(run, (0.0, 150.0), horizon_s=0.1)
    n = fit.counts["residuals"] // 2
    assert abs(fit.sigma_range[0] - 0.1) < _tol(0.1, n)
    assert abs(fit.sigma_bearing[0] - 0.01) < _tol(0.01, n)
    assert abs(fit.sigma_range_landmark[0] - 0.25) < _tol(0.25, n)
    assert abs(fit.sigma_bearing_landmark[0] - 0.025) < _tol(0.025, n)
    assert fit.as_dict()["sigma_range_landmark"] == list(fit.sigma_range_landmark)


def test_fit_noise_without_landmark_measurements_gives_them_the_fit_of_all():
    run = _synthetic_run(0.05, 0.1, 0.1, 0.01, T=301)
    no_lm = AlignedRun(run.times, run.truth, run.segments, run.rel,
                       [np.zeros((0, 4))] * len(run.times), run.landmarks)  # fmt: skip
    fit = fit_noise(no_lm, (0.0, 30.0), horizon_s=0.1)
    assert fit.sigma_range_landmark == fit.sigma_range
    assert fit.sigma_bearing_landmark == fit.sigma_bearing


@pytest.fixture(scope="module")
def short_run():
    return _synthetic_run(0.05, 0.1, 0.1, 0.01, T=601, seed=21)


def _nees(run, cfg, mode):
    from activesense.experiments.mrclam import evaluate

    return float(np.mean(evaluate(run, run_filter(run, cfg, mode))["nees"]))


def test_consistency_scales_make_an_overconfident_filter_consistent(short_run):
    """The filter told the landmark measurements 3 times less noisy than they are is
    overconfident; the landmark scale found makes its NEES 3 on the same data (checked by
    running the filter again with the returned config). The robot-to-robot noise it was told
    right keeps its scale of 1, and the landmark scale lies between 1 and the true 3 (the
    robot measurements and the odometry carry part of the information)."""
    from activesense.experiments.mrclam import NEES_TOL, consistency_scales

    told = MrclamConfig(sigma_v=0.05, sigma_w=0.1, sigma_range=0.1, sigma_bearing=0.01,
                        sigma_range_landmark=0.1 / 3, sigma_bearing_landmark=0.01 / 3,
                        gate_prob=None)  # fmt: skip
    cfg, scales = consistency_scales(short_run, told)
    assert scales["robot"]["scale"] == 1.0
    c = scales["landmark"]
    assert c["nees_before"] > 10
    assert 1.3 < c["scale"] < 3.5
    assert abs(math.log(c["nees"] / 3.0)) < 3 * NEES_TOL
    assert c["runs"] <= 6
    again = _nees(short_run, cfg, "cl-landmarks")  # the config as returned, run once more
    assert again == pytest.approx(c["nees"], rel=1e-9)
    assert cfg.sigma_range == 0.1
    assert cfg.sigma_range_landmark == pytest.approx(0.1 / 3 * c["scale"])
    assert cfg.sigma_bearing_landmark == pytest.approx(0.01 / 3 * c["scale"])


def test_consistency_scales_never_make_the_noise_smaller(short_run):
    from activesense.experiments.mrclam import consistency_scales

    wide = MrclamConfig(sigma_v=0.05, sigma_w=0.1, sigma_range=0.5, sigma_bearing=0.05,
                        gate_prob=None)  # fmt: skip
    cfg, scales = consistency_scales(short_run, wide)
    assert all(c["scale"] == 1.0 and c["runs"] == 1 for c in scales.values())
    assert scales["robot"]["nees_before"] < 3.0
    assert cfg.sigma_range == 0.5 and cfg.sigma_range_landmark == 0.5


def test_consistency_scales_judge_by_the_robots_with_ground_truth(short_run):
    """A robot without ground truth after the first step is left out of the NEES (not a NaN
    that stops the search); a part with ground truth at its first step only (where every
    filter starts at the truth) scales nothing."""
    from activesense.experiments.mrclam import consistency_scales

    told = MrclamConfig(sigma_v=0.05, sigma_w=0.1, sigma_range=0.1, sigma_bearing=0.01,
                        sigma_range_landmark=0.1 / 3, sigma_bearing_landmark=0.01 / 3,
                        gate_prob=None)  # fmt: skip
    truth = short_run.truth.copy()
    truth[1:, 2] = np.nan
    part = AlignedRun(short_run.times, truth, short_run.segments, short_run.rel, short_run.lm,
                      short_run.landmarks)  # fmt: skip
    _, scales = consistency_scales(part, told)
    c = scales["landmark"]
    assert math.isfinite(c["nees"]) and c["scale"] > 1.3
    assert abs(math.log(c["nees"] / 3.0)) < 0.1
    blind = AlignedRun(short_run.times, np.where(np.arange(len(truth))[:, None, None] > 0,
                       np.nan, short_run.truth), short_run.segments, short_run.rel, short_run.lm,
                       short_run.landmarks)  # fmt: skip
    cfg, none = consistency_scales(blind, told)
    assert all(v["scale"] == 1.0 for v in none.values())
    assert cfg.sigma_range_landmark == told.sigma_range_landmark
