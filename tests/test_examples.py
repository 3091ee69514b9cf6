"""The examples in examples/ and the README's quickstart run, and print what they should.

Each example is run as a script (``sys.executable``, a fresh process) and its key lines are
checked against values computed here independently of the library: closed-form information
matrices, a forward Kalman filter, a dense grid, a hand-written EKF.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import activesense

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
FLOAT = r"(-?\d+\.\d+(?:e[-+]?\d+)?)"


def run_example(name: str) -> str:
    """Run examples/<name> as a script with the activesense this test imports; its stdout."""
    env = dict(os.environ)
    lib = str(Path(activesense.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (lib, env.get("PYTHONPATH")) if p)
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / name)],
        capture_output=True,
        text=True,
        timeout=600,  # the first run may compile the numba kernels
        env=env,
        cwd=ROOT,
    )
    assert proc.returncode == 0, f"{name} exited {proc.returncode}:\n{proc.stderr}"
    return proc.stdout


def number(out: str, label: str) -> float:
    m = re.search(re.escape(label) + r"\s*" + FLOAT, out)
    assert m, f"no {label!r} in:\n{out}"
    return float(m.group(1))


def cv_prior(x, P, dt, q):
    """x(k+1|k), P(k+1|k) of the constant-velocity model, Eq. (3.83), in closed form."""
    I2 = np.eye(2)
    Phi = np.block([[I2, dt * I2], [0 * I2, I2]])
    Q = q * np.block([[dt**3 / 3 * I2, dt**2 / 2 * I2], [dt**2 / 2 * I2, dt * I2]])
    return Phi, Q, Phi @ x, Phi @ P @ Phi.T + Q


def test_gsr_team():
    out = run_example("gsr_team.py")
    _, _, x_pred, P_pred = cv_prior(
        np.array([0.0, 0.0, 1.0, 0.5]), np.diag([4.0, 4.0, 1.0, 1.0]), 0.1, 1.0
    )
    rows = re.findall(
        r"robot \d: \(\s*" + FLOAT + r",\s*" + FLOAT + r"\) -> \(" + FLOAT + ", " + FLOAT, out
    )
    assert len(rows) == 4, out
    now, nxt = np.array(rows, dtype=float)[:, :2], np.array(rows, dtype=float)[:, 2:]
    # Fisher information of each sensor at its next position (Eq. 3.26), by hand
    sigmas = [(0.2, 0.05), (0.2, 0.05), (0.2, None), (None, 0.05)]
    Y = np.linalg.inv(P_pred[:2, :2])
    for p, (sd, st) in zip(nxt - x_pred[:2], sigmas, strict=True):
        d = np.linalg.norm(p)
        u, w = p / d, np.array([-p[1], p[0]]) / d
        Y = (
            Y
            + (np.outer(u, u) / sd**2 if sd else 0)
            + (np.outer(w, w) / (st * d) ** 2 if st else 0)
        )
    trace = np.trace(np.linalg.inv(Y))
    assert number(out, "trace at the next positions:") == pytest.approx(trace, rel=1e-6)
    assert number(out, "trace at the next positions:") < number(out, "trace if the team stays:")
    assert np.all(np.linalg.norm(nxt - now, axis=1) <= 1.0 + 1e-6)  # r
    assert np.all(np.linalg.norm(nxt - x_pred[:2], axis=1) >= 1.0 - 1e-6)  # rho


def test_cl_update_matches_the_dense_ekf():
    out = run_example("cl_update.py")
    assert number(out, "max difference from the dense EKF:") < 1e-9
    assert "rank of the whitened Jacobian: 6" in out  # 3(N - 1), no landmarks
    prior, post = re.search(r"prior " + FLOAT + ", posterior " + FLOAT, out).groups()
    assert float(post) < float(prior)


def test_formation_ram_beats_a_dense_grid():
    out = run_example("formation_ram.py")
    P = np.array([[0.30, 0.12, 0.02], [0.12, 0.20, -0.01], [0.02, -0.01, 0.05]])
    p0, r, sb = np.array([-3.0, 2.0]), 0.5, 0.05
    d0 = np.linalg.norm(p0)
    W2 = np.diag([1.0, 1.0, d0 * d0])

    def f(p):  # Eq. (2.13) with h_beta of Eq. (2.11), written out
        d2 = (p**2).sum(axis=-1)
        h = np.stack([-p[..., 1] / d2, p[..., 0] / d2, -np.ones_like(d2)], axis=-1)
        Ph = h @ P
        return -np.einsum("...i,ij,...j->...", Ph, W2, Ph) / ((h * Ph).sum(axis=-1) + sb**2)

    g = np.linspace(-r, r, 801)
    pts = p0 + np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    pts = pts[np.linalg.norm(pts - p0, axis=1) <= r]
    x, y = re.search(r"RAM next position: \(" + FLOAT + ", " + FLOAT, out).groups()
    p = np.array([float(x), float(y)])
    f_ram = number(out, "RAM objective:")
    assert np.linalg.norm(p - p0) <= r + 1e-9
    assert f(p) == pytest.approx(f_ram, rel=1e-7)
    assert f_ram <= f(pts).min() + 1e-12
    assert f_ram <= number(out, "GBS (50 cells) objective:") + 1e-12


def test_multistep_plan_by_a_forward_kalman_filter():
    out = run_example("multistep_plan.py")
    x0, P0 = np.array([0.0, 0.0, 3.0, 1.0]), np.diag([4.0, 4.0, 1.0, 1.0])
    rows = re.findall(r"step \d: \(" + FLOAT + ", " + FLOAT, out)
    ps = np.array(rows, dtype=float)
    assert ps.shape == (5, 2), out
    steps = np.linalg.norm(np.diff(np.vstack([[12.0, 16.0], ps]), axis=0), axis=1)
    assert np.all(steps <= 1.2 + 1e-6)
    # Eq. (4.10) without inflation: a Kalman filter linearized at the predicted target's track
    x, P = x0, P0
    for p in ps:
        Phi, Q, x, P = cv_prior(x, P, 0.1, 1.0)
        u = (p - x[:2]) / np.linalg.norm(p - x[:2])
        H = np.r_[u, 0.0, 0.0]
        PH = P @ H
        P = P - np.outer(PH, PH) / (H @ PH + 0.2**2)
    plain = float(re.search(r"the plan: .* without inflation " + FLOAT, out).group(1))
    # (at q = 1e-6, Table 4.2's, the banded solve of Q^-1 ~ 1e9 agrees only to ~1e-5)
    assert plain == pytest.approx(np.trace(P[:2, :2]), rel=1e-8)
    inflated = [float(v) for v in re.findall(r"\(Eq\. 4\.15\) " + FLOAT, out)]
    assert inflated[0] < min(inflated[1:])  # the plan beats standing still and straight at it


def test_readme_quickstart_runs():
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README.md has no ```python block"
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {"__name__": "__readme__"})
