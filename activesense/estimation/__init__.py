"""Shared EKF pieces: motion and measurement models, Jacobians, angle handling."""

from activesense.estimation.angles import wrap_angle
from activesense.estimation.ekf import position_posterior_cov, predict, update
from activesense.estimation.measurement import (
    Sensor,
    full_jacobian,
    jacobian,
    measure,
    noise_cov,
    residual,
)
from activesense.estimation.target import (
    cv_model,
    discretize,
    nth_order_model,
    ou_model,
    ou_speed_sigma,
)

__all__ = [
    "Sensor",
    "cv_model",
    "discretize",
    "full_jacobian",
    "jacobian",
    "measure",
    "noise_cov",
    "nth_order_model",
    "ou_model",
    "ou_speed_sigma",
    "position_posterior_cov",
    "predict",
    "residual",
    "update",
    "wrap_angle",
]
