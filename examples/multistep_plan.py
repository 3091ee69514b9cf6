"""A K-step plan of a distance-only sensor tracking a moving target (Chapter 4).

The sensor plans its next K = 5 positions at once so that the trace of the target's position
covariance at step K is smallest (Eq. 4.15), moving at most r per step and staying rho from
the predicted target. ``plan`` runs Gauss-Seidel over the K steps (Algorithm 4), each step in
closed form (Algorithm 3) with a banded Cholesky solve (Eq. 4.42). It is compared with two
plans that are not optimized: standing still, and driving straight at the target.

Run: ``python examples/multistep_plan.py``.

References
----------
Dissertation (shared/seed), Chapter 4: Eqs. (4.10)-(4.15), Algorithms 3-4, Section 4.5.1.
"""

import numpy as np

from activesense.estimation import cv_model
from activesense.tracking.multistep import objective, plan

# Section 4.5.1's set-up: constant-velocity target, dt = 0.1 s, sigma = 0.2 m, r = 1.2 m.
Phi, Q = cv_model(dt=0.1, q=1.0)  # Table 4.1's q
x0 = np.array([0.0, 0.0, 3.0, 1.0])  # target [px, py, vx, vy]
P0 = np.diag([4.0, 4.0, 1.0, 1.0])
sensor = np.array([12.0, 16.0])
K, r, rho, sigma = 5, 1.2, 0.2, 0.2

positions = plan(x0, P0, Phi, Q, sensor, K, r, rho, sigma)

still = np.tile(sensor, (K, 1))
toward = sensor - np.outer(np.arange(1, K + 1), r * sensor / np.linalg.norm(sensor))

print(f"sensor at ({sensor[0]:.2f}, {sensor[1]:.2f}); plan for K = {K}:")
prev = sensor
for k, p in enumerate(positions, start=1):
    print(f"  step {k}: ({p[0]:.9f}, {p[1]:.9f}), step length {np.linalg.norm(p - prev):.4f} m")
    prev = p
for name, ps in (("the plan", positions), ("standing still", still), ("straight at it", toward)):
    inflated = objective(x0, P0, Phi, Q, ps, sigma)
    plain = objective(x0, P0, Phi, Q, ps, sigma, inflate=False)
    print(f"{name:>15}: tr P_K (Eq. 4.15) {inflated:.9f}, without inflation {plain:.9f}")
