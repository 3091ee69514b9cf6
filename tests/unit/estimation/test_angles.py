import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from activesense.estimation.angles import wrap_angle


def test_wrap_interval_ends():
    assert wrap_angle(np.pi) == np.pi
    assert wrap_angle(-np.pi) == np.pi
    assert wrap_angle(3 * np.pi) == np.pi
    assert wrap_angle(0.0) == 0.0


@given(st.floats(-1e3, 1e3))
def test_wrap_is_in_interval_and_equivalent(a):
    w = wrap_angle(a)
    assert -np.pi < w <= np.pi
    assert abs(np.sin(w) - np.sin(a)) < 1e-9 and abs(np.cos(w) - np.cos(a)) < 1e-9


def test_wrap_array_leaves_input():
    a = np.array([4.0, -4.0, 0.5])
    b = a.copy()
    w = wrap_angle(a)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(w, [4.0 - 2 * np.pi, -4.0 + 2 * np.pi, 0.5])
