"""Chapter 2: active formation control -- the follower's globally optimal next position.

Solvers (``from activesense.formation import ram, gbs, mtf, crm, mme``):

* :func:`ram` -- relaxed algebraic method, the global minimiser of Eq. (2.13) on the disk;
  :func:`ram_solve` gives the same with diagnostics (:class:`RamResult`).
* :func:`gbs`, :func:`mtf`, :func:`crm`, :func:`mme` -- the baselines of Section 2.5.

Follower EKF (the runtime's "formation follower" role): :func:`predict`, :func:`update`,
:func:`bearing`, :func:`rotate_then_translate`, :func:`apply_command`, :class:`FollowerNoise`,
:class:`MotionCommand`; the objective: :func:`objective`, :func:`weighted_trace`.

References
----------
Dissertation (shared/seed), Chapter 2.
"""

from activesense.formation.follower import (
    FollowerNoise,
    MotionCommand,
    apply_command,
    bearing,
    bearing_jacobian,
    motion,
    motion_jacobians,
    predict,
    rotate_then_translate,
    update,
)
from activesense.formation.problem import (
    PolarCoefficients,
    objective,
    objective_polar,
    polar_coefficients,
    posterior_weighted_trace,
    weight_matrix,
    weighted_trace,
)
from activesense.formation.solvers import (
    RamResult,
    crm,
    disk_grid,
    gbs,
    mme,
    mtf,
    ram,
    ram_solve,
)

__all__ = [
    "FollowerNoise",
    "MotionCommand",
    "PolarCoefficients",
    "RamResult",
    "apply_command",
    "bearing",
    "bearing_jacobian",
    "crm",
    "disk_grid",
    "gbs",
    "mme",
    "motion",
    "motion_jacobians",
    "mtf",
    "objective",
    "objective_polar",
    "polar_coefficients",
    "posterior_weighted_trace",
    "predict",
    "ram",
    "ram_solve",
    "rotate_then_translate",
    "update",
    "weight_matrix",
    "weighted_trace",
]
