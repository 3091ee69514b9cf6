"""A follower's next position in its disk by the relaxed algebraic method (RAM, Chapter 2).

A follower keeps a slot p0 in the leader's frame and measures only the bearing to the leader.
Its next relative position may be anywhere in the disk ||p - p0|| <= r; it picks the one whose
bearing measurement shrinks the weighted trace tr(W P W), W = diag(1, 1, ||p0||), the most
(Eq. 2.13). RAM finds the global minimizer from the roots of two resultant polynomials
(Section 2.4); a square grid over the disk (GBS, Section 2.5) is the brute-force baseline.

Run: ``python examples/formation_ram.py``.

References
----------
Dissertation (shared/seed), Chapter 2: Eq. (2.13), Sections 2.4-2.5.
"""

import numpy as np

from activesense.formation import (
    gbs,
    objective,
    posterior_weighted_trace,
    ram_solve,
    weighted_trace,
)

# The follower's predicted relative pose covariance P_{k+1|k} of [x, y, phi].
P = np.array(
    [
        [0.30, 0.12, 0.02],
        [0.12, 0.20, -0.01],
        [0.02, -0.01, 0.05],
    ]
)
p0 = np.array([-3.0, 2.0])  # the slot: 3 m behind, 2 m to the left of the leader
r = 0.5  # how far from the slot the follower may go this step [m]
sigma_beta = 0.05  # bearing noise [rad]
d0 = float(np.linalg.norm(p0))

res = ram_solve(P, p0, r, sigma_beta)
p_grid = gbs(P, p0, r, sigma_beta, cells=50)

print(f"slot p0: ({p0[0]:.2f}, {p0[1]:.2f}), disk radius {r} m")
print(f"RAM next position: ({res.p[0]:.9f}, {res.p[1]:.9f}) on the circle: {res.active}")
print(f"distance from the slot: {np.linalg.norm(res.p - p0):.6f} m")
print(f"RAM objective: {res.objective:.12f}")
print(f"GBS (50 cells) objective: {float(objective(P, p_grid, sigma_beta, d0)):.12f}")
print(f"tr(W P W): prior {weighted_trace(P, d0):.6f}, ", end="")
print(
    f"after a bearing at the slot {float(posterior_weighted_trace(P, p0, sigma_beta, d0)):.6f}, ",
    end="",
)
print(f"at RAM's point {float(posterior_weighted_trace(P, res.p, sigma_beta, d0)):.6f}")
