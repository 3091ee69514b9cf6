"""optimal_single (Algorithm 1) against a dense search of its feasible set, case by case."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from activesense.tracking import Sensor, case_of, nearest_feasible, objective, optimal_single
from activesense.tracking._circle_poly import circle_coeffs
from activesense.tracking.stationary import circle_critical_points, laurent_numerator

SENSORS = {
    "distance+bearing": Sensor(sigma_d=2.0, sigma_theta=math.sqrt(0.5)),
    "bearing": Sensor(sigma_theta=0.5),
    "distance": Sensor(sigma_d=math.sqrt(2.0)),
}


def rot(a):
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def f_of(P, pts, sensor):
    """Trace of Eq. (3.26) at many points, written out independently (direct 2x2 inverse)."""
    Y0 = np.linalg.inv(P)
    x, y = pts[:, 0], pts[:, 1]
    d = x * x + y * y
    a, b = sensor.info_d, sensor.info_theta
    Ms = np.empty((len(x), 2, 2))
    Ms[:, 0, 0] = Y0[0, 0] + a * x * x / d + b * y * y / d**2
    Ms[:, 1, 1] = Y0[1, 1] + a * y * y / d + b * x * x / d**2
    Ms[:, 0, 1] = Ms[:, 1, 0] = Y0[0, 1] + a * x * y / d - b * x * y / d**2
    return np.trace(np.linalg.inv(Ms), axis1=1, axis2=2)


def circle(cx, cy, R, n):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([cx + R * np.cos(t), cy + R * np.sin(t)], axis=1)


def dense_min(P, c, r, rho, sensor, obstacles=(), n=6000):
    """Least objective over a dense sampling of the feasible set (its boundary and interior)."""
    pts = [circle(c[0], c[1], r, n), circle(0, 0, rho, n)]
    pts += [circle(o[0][0], o[0][1], o[1], n) for o in obstacles]
    rr, tt = np.meshgrid(np.linspace(0, r, 40), np.linspace(0, 2 * np.pi, 120))
    pts.append(np.stack([c[0] + (rr * np.cos(tt)).ravel(), c[1] + (rr * np.sin(tt)).ravel()], 1))
    X = np.concatenate(pts)
    ok = (np.hypot(X[:, 0] - c[0], X[:, 1] - c[1]) <= r) & (np.hypot(X[:, 0], X[:, 1]) >= rho)
    for o, R in obstacles:
        ok &= np.hypot(X[:, 0] - o[0], X[:, 1] - o[1]) >= R
    X = X[ok]
    if X.shape[0] == 0:
        return None
    return f_of(P, X, sensor).min()


def feasible(p, c, r, rho, obstacles=(), tol=1e-7):
    ok = np.hypot(*(p - c)) <= r + tol and np.hypot(*p) >= rho - tol
    for o, R in obstacles:
        ok = ok and np.hypot(*(p - np.asarray(o))) >= R - tol
    return ok


@st.composite
def instances(draw, case=None, with_obstacles=False):
    lam1 = draw(st.floats(0.05, 20.0))
    ratio = draw(st.sampled_from([1.0, 0.999999, 0.5, 0.1, 0.01]) | st.floats(0.01, 1.0))
    ang = draw(st.floats(-math.pi, math.pi))
    P = rot(ang) @ np.diag([lam1, lam1 * ratio]) @ rot(ang).T
    P = 0.5 * (P + P.T)
    cn = draw(st.floats(0.5, 15.0))
    cang = draw(st.floats(-math.pi, math.pi))
    c = cn * np.array([math.cos(cang), math.sin(cang)])
    r = cn * draw(st.floats(0.02, 0.98))
    case = case or draw(st.sampled_from(["I", "II", "III", "IV"]))
    tau = math.sqrt(cn * cn - r * r)
    if case == "I":
        rho = (cn - r) * draw(st.floats(0.0, 1.0))
    elif case == "II":
        rho = tau + (cn + r - tau) * draw(st.floats(0.0, 0.999))
    elif case == "III":
        rho = (cn - r) + (tau - (cn - r)) * draw(st.floats(0.001, 0.999))
    else:
        rho = (cn + r) * draw(st.floats(1.001, 1.5))
    sensor = SENSORS[draw(st.sampled_from(sorted(SENSORS)))]
    obstacles = ()
    if with_obstacles:
        k = draw(st.integers(1, 2))
        obs = []
        for _ in range(k):
            # obstacles near the reachable disk so that they cut it
            oa = draw(st.floats(-math.pi, math.pi))
            od = r * draw(st.floats(0.0, 1.5))
            o = c + od * np.array([math.cos(oa), math.sin(oa)])
            obs.append((o, r * draw(st.floats(0.1, 0.8))))
        obstacles = tuple(obs)
    return P, c, r, rho, sensor, obstacles


def check(P, c, r, rho, sensor, obstacles=(), backend="numba"):
    p, info = optimal_single(
        P, c, r, rho, sensor, obstacles=obstacles, return_info=True, backend=backend
    )
    assert info["backend"] == ("numpy" if obstacles else backend)
    ref = dense_min(P, c, r, rho, sensor, obstacles)
    if ref is None:  # empty (or measure-zero) feasible set: a feasible point or D'
        if feasible(p, c, r, rho, obstacles):
            return info
        assert info["case"] in ("IV", "infeasible")
        np.testing.assert_allclose(
            p, c * (np.linalg.norm(c) + r) / np.linalg.norm(c), rtol=1e-9, atol=1e-9
        )
        return info
    assert feasible(p, c, r, rho, obstacles), (p, c, r, rho)
    fp = f_of(P, p[None, :], sensor)[0]
    assert fp <= ref * (1 + 1e-9) + 1e-12, (fp, ref, info)
    assert math.isclose(fp, info["objective"], rel_tol=1e-9)
    return info


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("case", ["I", "II", "III", "IV"])
@settings(max_examples=60, deadline=None, derandomize=True)
@given(data=st.data())
def test_never_worse_than_dense_search(case, backend, data):
    P, c, r, rho, sensor, _ = data.draw(instances(case=case))
    info = check(P, c, r, rho, sensor, backend=backend)
    # ||c|| as optimal_single computes it (math.hypot): instances drawn on a case boundary
    # (rho = sqrt(||c||^2 - r^2) exactly) are split by the last bit of ||c||
    assert info["case"] == case_of(math.hypot(c[0], c[1]), r, rho)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(inst=instances(with_obstacles=True))
def test_obstacles_never_worse_than_dense_search(inst):
    check(*inst)


def test_case_labels():
    assert case_of(10.0, 1.0, 2.0) == "I"
    assert case_of(10.0, 1.0, 9.99) == "II"
    assert case_of(10.0, 4.0, 7.0) == "III"
    assert case_of(10.0, 1.0, 11.0) == "IV"
    assert case_of(10.0, 0.0, 1.0) == "r=0"


def test_equal_eigenvalues_case_i_goes_to_d():
    c = np.array([3.0, 4.0])
    for sensor in SENSORS.values():
        p = optimal_single(2.0 * np.eye(2), c, 1.0, 1.0, sensor)
        np.testing.assert_allclose(p, c / 5.0 * 4.0, atol=1e-12)  # D = c (|c| - r) / |c|


def test_remark_15_special_cases_go_to_g():
    c = np.array([2.0, 1.0])
    cn = np.linalg.norm(c)
    # (i) lambda1 = lambda2 in Case II: f0 constant on EGF -> G
    p = optimal_single(np.eye(2), c, 1.0, 2.05, SENSORS["bearing"])
    np.testing.assert_allclose(p, 2.05 * c / cn, atol=1e-9)
    # (ii) distance and bearing with rho = sigma_d / sigma_theta (Appendix A.11)
    s = Sensor(sigma_d=1.025, sigma_theta=0.5)
    P = rot(0.3) @ np.diag([3.0, 0.5]) @ rot(0.3).T
    p = optimal_single(P, c, 1.0, 2.05, s)
    np.testing.assert_allclose(p, 2.05 * c / cn, atol=1e-9)
    assert case_of(cn, 1.0, 2.05) == "II"


def test_case_iv_goes_to_d_prime_and_r0_stays():
    c = np.array([1.0, -1.0])
    p = optimal_single(np.diag([2.0, 1.0]), c, 0.5, 5.0, SENSORS["distance"])
    np.testing.assert_allclose(p, c * (np.sqrt(2) + 0.5) / np.sqrt(2))
    p = optimal_single(np.diag([2.0, 1.0]), c, 0.0, 0.5, SENSORS["bearing"])
    np.testing.assert_array_equal(p, c)


def test_r_above_norm_c_is_clipped():
    c = np.array([1.0, 0.0])
    p1 = optimal_single(np.diag([2.0, 1.0]), c, 5.0, 0.5, SENSORS["bearing"])
    p2 = optimal_single(np.diag([2.0, 1.0]), c, 1.0, 0.5, SENSORS["bearing"])
    np.testing.assert_allclose(p1, p2)


def test_lemma7_rotation_equivariance():
    P = np.diag([4.0, 0.5])
    c = np.array([6.0, 2.0])
    s = SENSORS["distance+bearing"]
    p0 = optimal_single(P, c, 1.2, 2.0, s)
    R = rot(0.77)
    p1 = optimal_single(R @ P @ R.T, R @ c, 1.2, 2.0, s)
    np.testing.assert_allclose(p1, R @ p0, atol=1e-9)


def test_distance_only_closed_form_matches_polynomial_path():
    # the distance-only candidates (3.67)-(3.70) versus the companion-matrix route
    rng = np.random.default_rng(3)
    for _ in range(50):
        l1, l2 = np.sort(rng.uniform(0.1, 3.0, 2))
        m = rng.normal(size=2) * 4
        R = np.linalg.norm(m) * rng.uniform(0.05, 0.95)
        pts, _ = circle_critical_points(m, R, l1, l2, 0.5, 0.0)
        P = np.diag([1 / l1, 1 / l2])
        fpoly = f_of(P, pts, Sensor(sigma_d=math.sqrt(2.0))).min()
        p = optimal_single(P, m, R, 0.0, Sensor(sigma_d=math.sqrt(2.0)))
        assert f_of(P, p[None], Sensor(sigma_d=math.sqrt(2.0)))[0] <= fpoly * (1 + 1e-9)


def test_structured_coefficients_match_the_symbolic_generator():
    rng = np.random.default_rng(0)
    for _ in range(20):
        l1, l2, a, b = rng.uniform(0.05, 3.0, 4)
        m = complex(*rng.normal(size=2) * 3)
        R = float(rng.uniform(0.1, 3.0))
        ref = np.array(circle_coeffs(m, m.conjugate(), R, l1, l2, a, b))
        got, _, _ = laurent_numerator(m, complex(R), l1, l2, a, b)
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())


def test_numerator_is_the_derivative_along_the_circle():
    l1, l2, a, b = 0.3, 1.7, 0.25, 2.0
    m, R = complex(2.0, -1.0), 0.8
    N, _, _ = laurent_numerator(m, complex(R), l1, l2, a, b)

    def hg(phi):
        w = m + R * np.exp(1j * phi)
        x, y = w.real, w.imag
        D = x * x + y * y
        h = (l1 + l2 + a) * D * D + b * D
        g = l1 * l2 * D * D + a * b * D + l1 * (a * D * y * y + b * x * x)
        g += l2 * (a * D * x * x + b * y * y)
        return h, g

    for phi in (0.1, 1.3, -2.2, 3.0):
        e = 1e-6
        (hp, gp), (hm, gm), (h, g) = hg(phi + e), hg(phi - e), hg(phi)
        fd = (hp - hm) / (2 * e) * g - h * (gp - gm) / (2 * e)
        z = np.exp(1j * phi)
        val = N[0].real + 2 * sum((N[k] * z**k).real for k in range(1, 6))
        assert math.isclose(val, fd, rel_tol=1e-6, abs_tol=1e-6)


def test_nearest_feasible():
    np.testing.assert_allclose(nearest_feasible([5.0, 0.0], 1.0, 2.0), [4.0, 0.0])
    np.testing.assert_allclose(nearest_feasible([2.5, 0.0], 1.0, 2.0), [2.0, 0.0])
    np.testing.assert_allclose(nearest_feasible([1.0, 0.0], 0.5, 2.0), [1.5, 0.0])
    p = nearest_feasible([5.0, 0.0], 1.0, 2.0, obstacles=[((4.0, 0.0), 0.5)])
    assert np.hypot(*(p - [4.0, 0.0])) >= 0.5 - 1e-9 and np.hypot(*(p - [5, 0])) <= 1 + 1e-9
    # the nearest point is on the obstacle and disk boundaries' intersection
    assert np.hypot(*p) < 4.0 + 0.5


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"prior_cov": np.array([[1.0, 0.5], [0.4, 1.0]])}, "symmetric"),
        ({"prior_cov": np.array([[1.0, 2.0], [2.0, 1.0]])}, "positive definite"),
        ({"prior_cov": np.array([[np.nan, 0.0], [0.0, 1.0]])}, "finite"),
        ({"r": -1.0}, "r must"),
        ({"rho": -0.1}, "rho must"),
        ({"c": np.array([np.inf, 0.0])}, "c must"),
        ({"sensor": None}, "sensor"),
        ({"obstacles": [((0.0, 1.0), -1.0)]}, "obstacles"),
    ],
    ids=["asym", "not-pd", "nan", "neg-r", "neg-rho", "inf-c", "no-sensor", "bad-obstacle"],
)
def test_invalid_inputs_raise(kwargs, field):
    args = {
        "prior_cov": np.eye(2),
        "c": np.array([3.0, 0.0]),
        "r": 1.0,
        "rho": 1.0,
        "sensor": SENSORS["bearing"],
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        optimal_single(**args)


def test_sensor_needs_a_modality():
    with pytest.raises(ValueError, match="sigma_d and sigma_theta"):
        Sensor()
    with pytest.raises(ValueError, match="sigma_d"):
        Sensor(sigma_d=-1.0)
    with pytest.raises(ValueError, match="sigma_theta"):
        Sensor(sigma_theta=float("inf"))


def test_objective_matches_independent_formula():
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    ps = np.array([[3.0, 1.0], [-2.0, 2.0]])
    s = [SENSORS["distance+bearing"], SENSORS["bearing"]]
    Y = np.linalg.inv(P)
    for p, sen in zip(ps, s, strict=True):
        H = []
        R = []
        if sen.sigma_d:
            H.append(p / np.linalg.norm(p))
            R.append(sen.sigma_d**2)
        if sen.sigma_theta:
            H.append(np.array([-p[1], p[0]]) / (p @ p))
            R.append(sen.sigma_theta**2)
        H = np.array(H)
        Y = Y + H.T @ np.diag(1 / np.array(R)) @ H
    assert math.isclose(objective(P, ps, s), np.trace(np.linalg.inv(Y)), rel_tol=1e-12)


@pytest.mark.parametrize("bad", ["numba ", "NumPy", None, "compiled"])
def test_unknown_backend_raises_naming_it(bad):
    with pytest.raises(ValueError, match=repr(bad).replace("(", r"\(")):
        optimal_single(np.eye(2), np.array([4.0, 1.0]), 1.0, 1.0, Sensor(sigma_d=1.0), backend=bad)
