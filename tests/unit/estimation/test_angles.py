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


def test_wrap_scalar_is_wrap_angle_bit_for_bit():
    import math

    from activesense.estimation.angles import wrap_scalar

    rng = np.random.default_rng(3)
    edges = [math.pi, -math.pi, 0.0, -0.0, 3 * math.pi, -3 * math.pi, 2 * math.pi, 1e-300]
    edges += [-1e-300, 1e6 * math.pi, math.nextafter(math.pi, 4), math.nextafter(-math.pi, -4)]
    for x in [*rng.uniform(-1e3, 1e3, 20_000), *rng.uniform(-4, 4, 20_000), *edges]:
        got, ref = wrap_scalar(float(x)), wrap_angle(float(x))
        assert got == ref and type(got) is float, (x, got, ref)
        assert -math.pi < got <= math.pi
