"""Test-wide settings: single-threaded BLAS (as the `activesense` command sets it); the target
sensors of the three kinds (range only, bearing only, both) that team tests mix."""

import pytest

from activesense.estimation.measurement import Sensor
from activesense.launch_scripts.common import pin_blas_threads

pin_blas_threads(1)


@pytest.fixture
def sensor_kinds() -> list[Sensor]:
    """A range-only, a bearing-only and a range-and-bearing target sensor."""
    return [
        Sensor(sigma_d=0.3, sigma_theta=None),
        Sensor(sigma_d=None, sigma_theta=0.05),
        Sensor(sigma_d=0.2, sigma_theta=0.03),
    ]
