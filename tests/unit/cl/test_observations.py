"""Stacking of the robots' raw measurements into the CL update's inputs, and the 3-sigma
short-range rule, against hand-computed distances."""

import numpy as np
import pytest

from activesense.cl.observations import landmark_observations, relative_observations

S_R, S_B = 0.05, 0.02  # 3 sigma_range = 0.15 m


def test_rows_are_stacked_in_robot_order_with_their_noise():
    rels = [np.array([[1, 2.0, 0.1], [2, 3.0, -0.2]]), np.zeros((0, 3)), np.array([[0, 4.0, 1.0]])]
    obs, skipped = relative_observations(rels, S_R, S_B)
    assert skipped == 0
    assert obs.pairs.tolist() == [[0, 1], [0, 2], [2, 0]]
    np.testing.assert_array_equal(obs.z, [[2.0, 0.1], [3.0, -0.2], [4.0, 1.0]])
    np.testing.assert_array_equal(obs.R[1], np.diag([S_R**2, S_B**2]))


CASES = [(0.10, False), (0.149, False), (0.151, True), (2.0, True)]


@pytest.mark.parametrize(("gap", "kept"), CASES)
def test_short_range_rule_looks_at_the_prior_distance(gap, kept):
    x = np.array([[0.0, 0.0, 0.0], [0.6 * gap, 0.8 * gap, 1.0], [5.0, 5.0, 0.0]])  # |d| = gap
    rels = [np.array([[1, 9.9, 0.0], [2, 7.0, 0.1]]), np.zeros((0, 3)), np.zeros((0, 3))]
    obs, skipped = relative_observations(rels, S_R, S_B, x)
    assert skipped == (0 if kept else 1)
    assert obs.pairs.tolist() == ([[0, 1], [0, 2]] if kept else [[0, 2]])


def test_nothing_measured_or_everything_too_close_gives_none():
    assert relative_observations([np.zeros((0, 3))] * 2, S_R, S_B) == (None, 0)
    x = np.zeros((2, 3))
    assert relative_observations([np.array([[1, 1.0, 0.0]]), np.zeros((0, 3))], S_R, S_B, x) == (
        None,
        1,
    )


def test_landmarks_are_stacked_with_robot_and_landmark_index():
    lms = [np.zeros((0, 3)), np.array([[4, 2.5, 0.3], [7, 1.0, -1.0]])]
    obs = landmark_observations(lms, S_R, S_B)
    assert obs.robots.tolist() == [1, 1] and obs.landmarks.tolist() == [4, 7]
    np.testing.assert_array_equal(obs.z, [[2.5, 0.3], [1.0, -1.0]])
    assert landmark_observations([np.zeros((0, 3))], S_R, S_B) is None


def test_a_nonpositive_sigma_is_refused_with_its_value():
    with pytest.raises(ValueError, match="sigma_range.*-1"):
        relative_observations([np.array([[1, 1.0, 0.0]]), np.zeros((0, 3))], -1.0, S_B)


def _loop_reference(rels):
    """The row-by-row stacking the concatenation replaced."""
    pairs, z = [], []
    for i, rel in enumerate(rels):
        for row in rel:
            pairs.append([i, int(row[0])])
            z.append([row[1], row[2]])
    return np.array(pairs, dtype=np.int64).reshape(-1, 2), np.array(z, dtype=float).reshape(-1, 2)


@pytest.mark.parametrize("seed", range(20))
def test_the_stacking_equals_the_row_by_row_loop(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 8))
    rels = []
    for i in range(n):
        others = [j for j in range(n) if j != i and rng.random() < 0.6]
        rows = [[j, rng.uniform(0.2, 9.0), rng.uniform(-3.1, 3.1)] for j in others]
        rels.append(np.array(rows, dtype=float).reshape(-1, 3))
    want_pairs, want_z = _loop_reference(rels)
    obs, skipped = relative_observations(rels, S_R, S_B)
    if not len(want_pairs):
        assert obs is None and skipped == 0
        return
    np.testing.assert_array_equal(obs.pairs, want_pairs)
    np.testing.assert_array_equal(obs.z, want_z)
    assert obs.z.flags.c_contiguous
    lm = landmark_observations(rels, S_R, S_B)
    np.testing.assert_array_equal(lm.robots, want_pairs[:, 0])
    np.testing.assert_array_equal(lm.landmarks, want_pairs[:, 1])
    np.testing.assert_array_equal(lm.z, want_z)


@pytest.mark.parametrize(
    ("rel", "match"),
    [
        (np.ones((2, 4)), r"rels\[1\].*\(2, 4\)"),
        (np.array([[np.nan, 1.0, 0.0]]), r"rels\[1\].*nan"),
    ],
)
def test_rows_of_another_shape_or_a_nonfinite_index_are_refused(rel, match):
    with pytest.raises(ValueError, match=match):
        relative_observations([np.zeros((0, 3)), rel], S_R, S_B)


def _obs(R):
    from activesense.cl.update import RelativeObservations

    n = len(R)
    return RelativeObservations(np.array([[0, 1]] * n), np.ones((n, 2)), R)


def test_the_noise_is_checked_whether_one_covariance_is_broadcast_or_each_is_given():
    good = np.diag([S_R**2, S_B**2])
    for bad, match in [
        (np.diag([1.0, -1.0]), r"R\[0\] must be positive definite"),
        (np.array([[1.0, 0.5], [0.4, 1.0]]), "symmetric"),
        (np.diag([1.0, np.inf]), "finite"),
    ]:
        with pytest.raises(ValueError, match=match):
            _obs(np.broadcast_to(bad, (5, 2, 2)))
        stack = np.array([good] * 5)
        stack[3] = bad
        with pytest.raises(ValueError, match=match.replace("0", "3")):
            _obs(stack)
    assert len(_obs(np.broadcast_to(good, (5, 2, 2)))) == 5
