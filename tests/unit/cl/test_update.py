"""The five CL updates against each other and against independent dense formulas; gating."""

import numpy as np
import pytest
from scipy.stats import chi2

from activesense.cl import (
    METHODS,
    LandmarkObservations,
    RelativeObservations,
    all_pairs,
    cl_update,
    jacobian,
    landmark_jacobian,
    landmark_predict,
    relative_predict,
)
from activesense.estimation.angles import wrap_angle


def _problem(seed, N=5, n_pairs=None, n_lm=4):
    rng = np.random.default_rng(seed)
    x = np.c_[rng.uniform(-8, 8, (N, 2)), rng.uniform(-np.pi, np.pi, N)].ravel()
    A = rng.standard_normal((3 * N, 3 * N)) * 0.1
    P = A @ A.T + np.diag(np.tile([0.05, 0.05, 0.01], N))
    truth = x + rng.multivariate_normal(np.zeros(3 * N), P)
    pairs = all_pairs(N)
    if n_pairs is not None:
        pairs = pairs[rng.permutation(len(pairs))[:n_pairs]]
    Rr = np.array([np.diag(rng.uniform(0.01, 0.05, 2)) for _ in pairs]).reshape(-1, 2, 2)
    Rr[:, 0, 1] = Rr[:, 1, 0] = 0.3 * np.sqrt(Rr[:, 0, 0] * Rr[:, 1, 1])  # correlated noise
    z = relative_predict(truth.reshape(N, 3), pairs)
    z = z + np.array([rng.multivariate_normal(np.zeros(2), r) for r in Rr]).reshape(-1, 2)
    z[:, 1] = wrap_angle(z[:, 1])
    rel = RelativeObservations(pairs, z, Rr)
    L = rng.uniform(-10, 10, (6, 2))
    robots = rng.integers(0, N, n_lm)
    lms = rng.integers(0, 6, n_lm)
    Rl = np.tile(np.diag([0.02, 0.01]), (n_lm, 1, 1))
    zl = landmark_predict(truth.reshape(N, 3), robots, L[lms]) + rng.normal(0, 0.1, (n_lm, 2))
    lm = LandmarkObservations(robots, lms, zl, Rl)
    return x, P, rel, lm, L


def _dense_reference(x, P, rel, lm, L, keep=None):
    """Independent batch EKF, Eqs. (5.7)-(5.8), with dense matrices and explicit noise."""
    N = len(x) // 3
    poses = x.reshape(N, 3)
    H = np.vstack(
        [
            jacobian(poses, rel.pairs).toarray(),
            landmark_jacobian(poses, lm.robots, L[lm.landmarks]).toarray(),
        ]
    )
    h = np.vstack(
        [relative_predict(poses, rel.pairs), landmark_predict(poses, lm.robots, L[lm.landmarks])]
    )
    z = np.vstack([rel.z, lm.z])
    r = z - h
    r[:, 1] = wrap_angle(r[:, 1])
    Rb = np.concatenate([rel.R, lm.R])
    if keep is not None:
        r, Rb = r[keep], Rb[keep]
        H = H.reshape(-1, 2, 3 * N)[keep].reshape(-1, 3 * N)
    Cn = np.zeros((2 * len(Rb), 2 * len(Rb)))
    for k, b in enumerate(Rb):
        Cn[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = b
    S = H @ P @ H.T + Cn
    K = P @ H.T @ np.linalg.inv(S)
    xp = x + K @ r.ravel()
    xp[2::3] = wrap_angle(xp[2::3])
    return xp, P - K @ S @ K.T


@pytest.mark.parametrize("method", METHODS, ids=METHODS)
@pytest.mark.parametrize(
    "case",
    [dict(), dict(n_pairs=7), dict(n_pairs=3, n_lm=0), dict(n_pairs=0)],
    ids=["all", "subset", "few", "lm-only"],
)
@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_methods_agree_with_dense_batch(method, case, backend):
    x, P, rel, lm, L = _problem(11, **case)
    if case.get("n_pairs") == 0:
        rel = RelativeObservations(np.zeros((0, 2), int), [], [])
    res = cl_update(x, P, rel, lm, L, method=method, backend=backend)
    xr, Pr = _dense_reference(x, P, rel, lm, L)
    dx = res.x - xr
    dx[2::3] = wrap_angle(dx[2::3])
    assert np.abs(dx).max() < 1e-9
    assert np.abs(res.P - Pr).max() < 1e-9
    assert np.allclose(res.P, res.P.T)
    assert res.accepted.all()
    if method.startswith("qr"):
        assert res.rank == np.linalg.matrix_rank(
            np.vstack(
                [jacobian(x.reshape(-1, 3), rel.pairs).toarray()] * (len(rel) > 0)
                + [landmark_jacobian(x.reshape(-1, 3), lm.robots, L[lm.landmarks]).toarray()]
                * (len(lm) > 0)
            )
        )


def test_relative_only_rank_is_3_n_minus_1():
    x, P, rel, lm, L = _problem(5, N=6, n_lm=0)
    res = cl_update(x, P, rel, method="qr-modified")
    assert res.rank == 3 * 5


def test_gating_matches_chi2_threshold_and_drops_outlier():
    x, P, rel, lm, L = _problem(3, N=4, n_lm=3)
    z = rel.z.copy()
    z[2, 0] += 25.0  # gross range outlier
    rel = RelativeObservations(rel.pairs, z, rel.R)
    prob = 0.99
    res = cl_update(x, P, rel, lm, L, method="qr-modified", gate_prob=prob)
    # Independent NIS per measurement from the dense model.
    N = 4
    poses = x.reshape(N, 3)
    H = np.vstack(
        [
            jacobian(poses, rel.pairs).toarray(),
            landmark_jacobian(poses, lm.robots, L[lm.landmarks]).toarray(),
        ]
    )
    h = np.vstack(
        [relative_predict(poses, rel.pairs), landmark_predict(poses, lm.robots, L[lm.landmarks])]
    )
    r = np.vstack([rel.z, lm.z]) - h
    r[:, 1] = wrap_angle(r[:, 1])
    Rb = np.concatenate([rel.R, lm.R])
    nis = np.array(
        [
            rk @ np.linalg.solve(H[2 * k : 2 * k + 2] @ P @ H[2 * k : 2 * k + 2].T + Rb[k], rk)
            for k, rk in enumerate(r)
        ]
    )
    assert np.allclose(res.nis, nis, rtol=1e-9)
    thr = chi2.ppf(prob, 2)
    assert np.array_equal(res.accepted, nis <= thr)
    assert not res.accepted[2]
    xr, Pr = _dense_reference(x, P, rel, lm, L, keep=np.flatnonzero(nis <= thr))
    assert np.allclose(res.x, xr, atol=1e-9) and np.allclose(res.P, Pr, atol=1e-9)


def test_bearing_residual_is_wrapped():
    # Robot 1 straight behind robot 0's heading +pi: a measured bearing of +pi - 0.01 against a
    # predicted -pi + 0.01 is a 0.02 rad residual, not 2 pi.
    x = np.array([0.0, 0.0, 0.0, -5.0, -1e-9, 0.0])
    P = np.diag([0.1, 0.1, 0.01, 0.1, 0.1, 0.01])
    h = relative_predict(x.reshape(2, 3), [[0, 1]])
    z = np.array([[5.0, wrap_angle(h[0, 1] - 0.02 * np.sign(h[0, 1]) * -1)]])
    rel = RelativeObservations([[0, 1]], z, [np.diag([0.01, 0.001])])
    for m in METHODS:
        res = cl_update(x, P, rel, method=m)
        assert res.nis[0] < 1.0
        assert np.abs(res.x - x).max() < 0.1


def test_validation_errors():
    with pytest.raises(ValueError, match="pairs"):
        RelativeObservations([[0, 0]], [[1.0, 0.0]], [np.eye(2)])
    with pytest.raises(ValueError, match="positive definite"):
        RelativeObservations([[0, 1]], [[1.0, 0.0]], [-np.eye(2)])
    with pytest.raises(ValueError, match="z must"):
        LandmarkObservations([0], [0], [[1.0, 0.0, 3.0]], [np.eye(2)])
    x, P = np.zeros(6), np.eye(6)
    rel = RelativeObservations([[0, 1]], [[1.0, 0.0]], [np.eye(2)])
    with pytest.raises(ValueError, match="method"):
        cl_update(x, P, rel, method="nope")
    with pytest.raises(ValueError, match="gate_prob"):
        cl_update(x, P, rel, gate_prob=1.5)
    with pytest.raises(ValueError, match="landmarks"):
        cl_update(x, P, lm=LandmarkObservations([0], [0], [[1.0, 0.0]], [np.eye(2)]))


def test_no_measurements_returns_prior():
    x, P = np.array([0.0, 0, 0, 1, 0, 0]), np.eye(6)
    res = cl_update(x, P)
    assert np.array_equal(res.x, x) and np.array_equal(res.P, P) and res.rank == 0


# --- The compiled qr-modified path (update._qr_modified) against the general numpy path.


def _general_path(*args, **kw):
    """cl_update by its numpy backend (blocks, NIS, gate and whitening in numpy, Algorithm 6
    on the CSR H, scipy Cholesky)."""
    return cl_update(*args, **kw, backend="numpy")


@pytest.mark.parametrize("gate", [None, 0.9], ids=["no-gate", "gate"])
@pytest.mark.parametrize(
    "case",
    [dict(), dict(n_pairs=7), dict(n_pairs=3, n_lm=0), dict(n_pairs=0), dict(N=12, n_lm=6)],
    ids=["all", "subset", "few", "lm-only", "N12"],
)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_compiled_qr_path_equals_general_path(case, gate, seed):
    x, P, rel, lm, L = _problem(seed, **case)
    if case.get("n_pairs") == 0:
        rel = RelativeObservations(np.zeros((0, 2), int), [], [])
    fast = cl_update(x, P, rel, lm, L, method="qr-modified", gate_prob=gate)
    ref = _general_path(x, P, rel, lm, L, method="qr-modified", gate_prob=gate)
    assert np.array_equal(fast.accepted, ref.accepted)
    assert np.allclose(fast.nis, ref.nis, rtol=1e-10, atol=0)
    assert fast.rank == ref.rank
    assert np.abs(fast.x - ref.x).max() < 1e-11
    assert np.abs(fast.P - ref.P).max() < 1e-11
    assert np.array_equal(fast.P, fast.P.T)
    if gate is not None:
        batch = cl_update(x, P, rel, lm, L, method="batch", gate_prob=gate)
        assert np.abs(fast.x - batch.x).max() < 1e-9 and np.abs(fast.P - batch.P).max() < 1e-9


def test_runtime_input_layouts():
    """The runtime's inputs (read-only broadcast noise, pairs as a column view, P from a
    transpose): same result as plain contiguous copies, inputs untouched."""
    x, P, rel, lm, L = _problem(4, N=6, n_lm=0)
    R = np.broadcast_to(np.diag([0.05**2, 0.02**2]), (len(rel), 2, 2))
    rel_b = RelativeObservations(rel.pairs, rel.z, R)
    rel_c = RelativeObservations(rel.pairs.copy(), rel.z.copy(), np.array(R))
    Pt = np.asfortranarray(P)
    x0, P0 = x.copy(), P.copy()
    a = cl_update(x, Pt, rel_b, method="qr-modified", gate_prob=0.99)
    b = cl_update(x.copy(), P.copy(), rel_c, method="qr-modified", gate_prob=0.99)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.P, b.P)
    assert np.array_equal(x, x0) and np.array_equal(P, P0)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_qr_modified_coincident_robots_raise(backend):
    x = np.array([1.0, 2.0, 0.0, 1.0, 2.0, 0.3])
    rel = RelativeObservations([[0, 1]], [[1.0, 0.0]], [np.eye(2)])
    with pytest.raises(ValueError, match="coincident"):
        cl_update(x, np.eye(6), rel, method="qr-modified", backend=backend)


def test_unknown_backend_raises_naming_it():
    x = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="'numba-cuda'"):
        cl_update(x, np.eye(6), method="qr-modified", backend="numba-cuda")


def test_runtime_warm_up_compiles_the_cl_kernels():
    """session.warm_up("fusion") loads (or compiles) the kernels cl_update calls, with the
    argument types of the session's own calls: no compilation is left for step 0."""
    import subprocess
    import sys

    code = """
import numpy as np
from activesense.cl import _kernel as k
from activesense.roles import fusion, robot, sim
from activesense.roles.params import FusionParams, RobotParams, SimParams
from activesense.roles.warmup import warm_up
from activesense.runtime import scenario
scn = scenario.load("default").with_overrides({"cl.gate_prob": 0.99}, robots_count=5)
fns = (k.cl_whiten, k.mhqr)
assert all(not f.signatures for f in fns)
warm_up(scn, "fusion")
sp, rp, fp = (X.from_scenario(scn) for X in (SimParams, RobotParams, FusionParams))
after = [len(f.signatures) for f in fns]
rng = np.random.default_rng(7)
world = sim.init(sp, rng)
fs = fusion.init(fp)
filters = [robot.init(rp, i) for i in scn.robot_ids]
one = (np.array([0.1]), np.array([0.01]), np.array([0.1]))
for _ in range(3):
    filters = [robot.propagate(rp, f, *one) for f in filters]
    fs, out = fusion.step(fp, fs, filters, sim.sense(sp, world, rng))
    assert out.accepted > 0
print(after, [len(f.signatures) for f in fns])
"""
    out = subprocess.run(
        [sys.executable, "-P", "-c", code], capture_output=True, text=True, timeout=600, check=True
    ).stdout.split("\n")[-2]
    assert out == "[1, 1] [1, 1]", out


def test_ensure_compiled_compiles_every_kernel_and_reports_progress():
    """activesense._compile.ensure_compiled: progress before each kernel module, then every
    entry-point kernel has a compiled (or cache-loaded) signature; a second call finds them
    all compiled already (nothing cold)."""
    from activesense._compile import ensure_compiled, kernel_dispatchers

    calls = []
    out = ensure_compiled(lambda name, i, n: calls.append((name, i, n)))
    names = [name for name, _, _ in out]
    assert names == ["tracking", "formation", "cl"]
    assert calls == [(name, i, 3) for i, name in enumerate(names)]
    assert all(isinstance(t, float) and t >= 0.0 and isinstance(c, bool) for _, t, c in out)
    for name, kernels in kernel_dispatchers().items():
        for k in kernels:
            assert k.signatures, f"{name}: {k.py_func.__name__} not compiled"
    assert not any(cold for _, _, cold in ensure_compiled())
