"""Next positions of a team of four trackers by Gauss-Seidel relaxation (GSR, Chapter 3).

A constant-velocity target is predicted one step ahead; four sensors of three modalities
(distance and bearing, distance only, bearing only) each may move ``r`` metres and must stay
``rho`` metres from the predicted target. GSR (Algorithm 2) lets them take turns: each
robot minimizes the trace of the posterior position covariance (Eq. 3.26) given the others'
latest positions, until a sweep improves it by less than 1 %.

Run: ``python examples/gsr_team.py``.

References
----------
Dissertation (shared/seed), Chapter 3: Eq. (3.26), Section 3.6, Algorithm 2.
"""

import numpy as np

from activesense.estimation import cv_model, predict
from activesense.tracking import Sensor, gsr, objective

# The target's estimate [px, py, vx, vy] and covariance, predicted one step (dt = 0.1 s).
x = np.array([0.0, 0.0, 1.0, 0.5])
P = np.diag([4.0, 4.0, 1.0, 1.0])
Phi, Q = cv_model(dt=0.1, q=1.0)
x_pred, P_pred = predict(x, P, Phi, Q)
prior_cov = P_pred[:2, :2]  # P_{k+1|k,11}

# The team: where each sensor is now and what it measures.
sensor_pos = np.array([[8.0, 1.0], [-6.0, 5.0], [2.0, -9.0], [-4.0, -7.0]])
sensors = [
    Sensor(sigma_d=0.2, sigma_theta=0.05),
    Sensor(sigma_d=0.2, sigma_theta=0.05),
    Sensor(sigma_d=0.2),  # distance only
    Sensor(sigma_theta=0.05),  # bearing only
]
r, rho = 1.0, 1.0  # travel per step and minimum distance to the target [m]

cs = sensor_pos - x_pred[:2]  # c_i, relative to the predicted target
ps, info = gsr(prior_cov, cs, r, rho, sensors, return_info=True)
next_pos = x_pred[:2] + ps

print(f"predicted target: {x_pred[0]:.3f} {x_pred[1]:.3f}")
for i, (now, nxt) in enumerate(zip(sensor_pos, next_pos, strict=True)):
    moved = np.linalg.norm(nxt - now)
    print(f"robot {i}: ({now[0]:.2f}, {now[1]:.2f}) -> ({nxt[0]:.9f}, {nxt[1]:.9f}), {moved:.3f} m")
print(f"GSR sweeps: {info['sweeps']} (converged: {info['converged']})")
print(f"trace if the team stays: {objective(prior_cov, cs, sensors):.9f}")
print(f"trace at the next positions: {objective(prior_cov, ps, sensors):.9f}")
