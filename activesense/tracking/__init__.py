"""Active target tracking, Chapter 3: one-step single- and multi-sensor motion strategies.

Multi-step tracking (Chapter 4) lives in activesense.tracking.multistep (not imported here).
"""

from activesense.estimation.measurement import Sensor
from activesense.tracking.conditional import (
    best_response_scalar,
    conditional_prior_adj,
    objective_scalar,
)
from activesense.tracking.geometry import project_feasible, theta_arcs, theta_grid
from activesense.tracking.information import (
    conditional_prior,
    information,
    objective,
    objective_gradient,
    posterior_cov,
)
from activesense.tracking.multi import gbes, gdc, gsr, gsr_converged, random_motion
from activesense.tracking.single import case_of, nearest_feasible, optimal_single

__all__ = [
    "Sensor",
    "best_response_scalar",
    "case_of",
    "conditional_prior",
    "conditional_prior_adj",
    "gbes",
    "gdc",
    "gsr",
    "gsr_converged",
    "information",
    "nearest_feasible",
    "objective",
    "objective_gradient",
    "objective_scalar",
    "optimal_single",
    "posterior_cov",
    "project_feasible",
    "random_motion",
    "theta_arcs",
    "theta_grid",
]
