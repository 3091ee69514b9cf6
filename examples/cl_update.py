"""One cooperative-localization update of three robots, QR-compressed, against the dense EKF.

Three robots, each with a pose [x, y, phi] and a joint 9 x 9 covariance, measure the range and
bearing to one another (all six ordered pairs, Eq. 5.2). ``cl_update`` whitens the noise,
factors the stacked Jacobian by the Modified Householder QR (Algorithm 6) and updates through
the compressed R (Eqs. 5.13-5.15). The same update is written out below as the plain EKF
(Eqs. 5.7-5.8) with the Jacobian of Eqs. (5.4)-(5.5) by hand: the two agree to round-off.

Run: ``python examples/cl_update.py``.

References
----------
Dissertation (shared/seed), Chapter 5: Eqs. (5.2)-(5.8), (5.13)-(5.15), Algorithm 6.
"""

import numpy as np

from activesense.cl import RelativeObservations, cl_update

rng = np.random.default_rng(0)
x = np.array([0.0, 0.0, 0.1, 4.0, 1.0, 1.6, 1.0, 5.0, -2.5])  # prior poses, 3 robots
A = rng.normal(size=(9, 9))
P = 0.01 * (A @ A.T) + 0.02 * np.eye(9)  # correlated prior covariance
truth = x + rng.multivariate_normal(np.zeros(9), P)

pairs = np.array([(i, j) for i in range(3) for j in range(3) if i != j])
R = np.array([np.diag([0.05**2, 0.02**2])] * len(pairs))  # range [m], bearing [rad]


def h(poses, i, j):
    """Range and bearing of robot j seen from robot i, Eq. (5.2), and its 2 x 9 Jacobian."""
    d = poses[j, :2] - poses[i, :2]
    rho2 = d @ d
    z = np.array([np.sqrt(rho2), np.arctan2(d[1], d[0]) - poses[i, 2]])
    E, B = d / np.sqrt(rho2), np.array([-d[1], d[0]]) / rho2  # Eqs. (5.4)-(5.5)
    H = np.zeros((2, 9))
    H[0, 3 * i : 3 * i + 2], H[1, 3 * i : 3 * i + 2], H[1, 3 * i + 2] = -E, -B, -1.0
    H[0, 3 * j : 3 * j + 2], H[1, 3 * j : 3 * j + 2] = E, B
    return z, H


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


z = np.array([h(truth.reshape(3, 3), i, j)[0] for i, j in pairs])
z += rng.normal(size=z.shape) * np.sqrt(R[:, [0, 1], [0, 1]])
z[:, 1] = wrap(z[:, 1])
result = cl_update(x, P, rel=RelativeObservations(pairs, z, R))  # method="qr-modified"

# The dense EKF: stack H and the residuals, K = P H^T S^-1, S = H P H^T + C_n.
pred = [h(x.reshape(3, 3), i, j) for i, j in pairs]
H = np.vstack([Hk for _, Hk in pred])
z_hat = np.array([zh for zh, _ in pred])
resid = np.c_[z[:, 0] - z_hat[:, 0], wrap(z[:, 1] - z_hat[:, 1])].ravel()
S = H @ P @ H.T + np.kron(np.eye(len(pairs)), R[0])
K = P @ H.T @ np.linalg.inv(S)
x_ekf, P_ekf = x + K @ resid, P - K @ S @ K.T
x_ekf[2::3] = wrap(x_ekf[2::3])

print("posterior poses (QR):", np.array2string(result.x, precision=4))
print(f"rank of the whitened Jacobian: {result.rank}")
print(f"trace of P: prior {np.trace(P):.4f}, posterior {np.trace(result.P):.4f}")
diff = max(np.abs(result.x - x_ekf).max(), np.abs(result.P - P_ekf).max())
print(f"max difference from the dense EKF: {diff:.3e}")
