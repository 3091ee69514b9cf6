"""Relative distance / bearing measurement models of Section 3.3.2, Eqs. (3.6)-(3.18)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from activesense.estimation.angles import wrap_angle


def _check_sigma(name: str, value: float | None) -> float | None:
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a positive finite number or None, got {value!r}"
        ) from None
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be a positive finite number or None, got {value!r}")
    return v


@dataclass(frozen=True)
class Sensor:
    """A target-observing sensor: which modalities it has and their noise.

    A modality is present when its standard deviation is given (kappa_d, kappa_theta of
    Eq. (3.26)); at least one must be.

    Attributes
    ----------
    sigma_d : float or None
        Standard deviation of the distance measurement [m]; None: no distance (kappa_d = 0).
    sigma_theta : float or None
        Standard deviation of the bearing measurement [rad]; None: no bearing (kappa_theta = 0).

    References
    ----------
    Chapter 3, Section 3.3.2 and Eq. (3.26) (sets M1, M2, M3; Remark 5).
    """

    sigma_d: float | None = None
    sigma_theta: float | None = None

    def __post_init__(self) -> None:
        sd = _check_sigma("sigma_d", self.sigma_d)
        st = _check_sigma("sigma_theta", self.sigma_theta)
        if sd is None and st is None:
            raise ValueError(
                "Sensor needs at least one modality: sigma_d and sigma_theta are both None"
            )
        object.__setattr__(self, "sigma_d", sd)
        object.__setattr__(self, "sigma_theta", st)

    @property
    def kappa_d(self) -> int:
        """1 when the sensor measures distance, else 0."""
        return 0 if self.sigma_d is None else 1

    @property
    def kappa_theta(self) -> int:
        """1 when the sensor measures bearing, else 0."""
        return 0 if self.sigma_theta is None else 1

    @property
    def info_d(self) -> float:
        """kappa_d / sigma_d^2 [1/m^2]."""
        return 0.0 if self.sigma_d is None else 1.0 / (self.sigma_d * self.sigma_d)

    @property
    def info_theta(self) -> float:
        """kappa_theta / sigma_theta^2 [1/rad^2]."""
        return 0.0 if self.sigma_theta is None else 1.0 / (self.sigma_theta * self.sigma_theta)

    @property
    def dim(self) -> int:
        """Measurement dimension m (1 or 2)."""
        return self.kappa_d + self.kappa_theta


def _check_sensor(sensor: Sensor) -> None:
    if not isinstance(sensor, Sensor):
        raise ValueError(f"sensor must be a Sensor, got {sensor!r}")


def _delta(target_pos: npt.ArrayLike, sensor_pos: npt.ArrayLike) -> npt.NDArray[np.float64]:
    t = np.asarray(target_pos, dtype=float)
    s = np.asarray(sensor_pos, dtype=float)
    if t.shape != (2,) or s.shape != (2,):
        raise ValueError(
            f"target_pos and sensor_pos must have shape (2,), got {t.shape} and {s.shape}"
        )
    d = t - s
    if not np.all(np.isfinite(d)):
        raise ValueError(f"positions must be finite, got {t!r} and {s!r}")
    if d[0] == 0.0 and d[1] == 0.0:
        raise ValueError(f"target and sensor coincide at {t!r}: distance and bearing undefined")
    return d


def measure(
    target_pos: npt.ArrayLike, sensor_pos: npt.ArrayLike, sensor: Sensor
) -> npt.NDArray[np.float64]:
    """Noise-free measurement of the target by the sensor, Eqs. (3.7)-(3.8).

    Parameters
    ----------
    target_pos : (2,) ndarray
        p_T, global frame [m].
    sensor_pos : (2,) ndarray
        p_S, global frame [m].
    sensor : Sensor

    Returns
    -------
    z : (m,) ndarray
        Distance first [m] (if present), then the bearing atan2(dy, dx) of p_T - p_S in the
        global frame [rad] (if present; the sensor's heading is taken as known and removed).

    References
    ----------
    Chapter 3, Eqs. (3.6)-(3.8), (3.12), (3.15).
    """
    _check_sensor(sensor)
    d = _delta(target_pos, sensor_pos)
    out = []
    if sensor.kappa_d:
        out.append(math.hypot(d[0], d[1]))
    if sensor.kappa_theta:
        out.append(math.atan2(d[1], d[0]))
    return np.array(out)


def jacobian(
    target_pos: npt.ArrayLike, sensor_pos: npt.ArrayLike, sensor: Sensor
) -> npt.NDArray[np.float64]:
    """Jacobian of :func:`measure` w.r.t. the target position (w.r.t. the sensor's: -H).

    Parameters
    ----------
    target_pos, sensor_pos : (2,) ndarray
    sensor : Sensor

    Returns
    -------
    H : (m, 2) ndarray
        Rows h_d^T = -p^T / ||p|| and h_theta^T = (J p)^T / (p^T p), with p = p_S - p_T and
        J = C(-pi/2), Eqs. (3.11), (3.14), (3.17).

    References
    ----------
    Chapter 3, Eqs. (3.10)-(3.18).
    """
    _check_sensor(sensor)
    d = _delta(target_pos, sensor_pos)
    rows = []
    n2 = float(d @ d)
    if sensor.kappa_d:
        rows.append(d / math.sqrt(n2))
    if sensor.kappa_theta:
        rows.append(np.array([-d[1], d[0]]) / n2)
    return np.array(rows)


def noise_cov(sensor: Sensor) -> npt.NDArray[np.float64]:
    """Measurement-noise covariance R = diag(sigma_d^2, sigma_theta^2) of the present modalities.

    Returns
    -------
    R : (m, m) ndarray

    References
    ----------
    Chapter 3, Eqs. (3.6), (3.12), (3.15).
    """
    _check_sensor(sensor)
    v = []
    if sensor.sigma_d is not None:  # kappa_d = 1
        v.append(sensor.sigma_d**2)
    if sensor.sigma_theta is not None:  # kappa_theta = 1
        v.append(sensor.sigma_theta**2)
    return np.diag(v)


def residual(z: npt.ArrayLike, z_pred: npt.ArrayLike, sensor: Sensor) -> npt.NDArray[np.float64]:
    """Innovation z - z_pred with the bearing component wrapped to (-pi, pi].

    Parameters
    ----------
    z, z_pred : (m,) ndarray
    sensor : Sensor

    Returns
    -------
    (m,) ndarray

    References
    ----------
    Chapter 3, Eq. (3.9).
    """
    _check_sensor(sensor)
    z = np.atleast_1d(np.asarray(z, dtype=float))
    z_pred = np.atleast_1d(np.asarray(z_pred, dtype=float))
    if z.shape != (sensor.dim,) or z_pred.shape != (sensor.dim,):
        raise ValueError(
            f"z and z_pred must have shape ({sensor.dim},), got {z.shape} and {z_pred.shape}"
        )
    r = z - z_pred
    if sensor.kappa_theta:
        r[-1] = wrap_angle(r[-1])
    return r


def full_jacobian(
    target_pos: npt.ArrayLike, sensor_pos: npt.ArrayLike, sensor: Sensor, n: int
) -> npt.NDArray[np.float64]:
    """Measurement matrix w.r.t. the full target state of dimension n = 2N, Eq. (3.10).

    Returns
    -------
    (m, n) ndarray
        [H 0]: the position block of :func:`jacobian`, zeros for the derivatives.
    """
    H = jacobian(target_pos, sensor_pos, sensor)
    out = np.zeros((H.shape[0], int(n)))
    out[:, :2] = H
    return out
