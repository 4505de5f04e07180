"""SE(2) algebra: property tests (hypothesis) and known answers."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pfslam.geometry import (
    angle_diff,
    between,
    compose,
    from_matrix,
    inverse,
    to_matrix,
    transform_points,
    wrap_angle,
)

coord = st.floats(-100, 100, allow_nan=False, allow_infinity=False)
ang = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
pose = st.tuples(coord, coord, ang).map(lambda t: np.array(t))


def close_pose(a, b, tol=1e-9):
    a = np.asarray(a)
    b = np.asarray(b)
    assert np.allclose(a[..., :2], b[..., :2], atol=tol * 100)
    assert np.all(np.abs(angle_diff(a[..., 2], b[..., 2])) < tol * 10)


@settings(max_examples=200, deadline=None)
@given(pose, pose, pose)
def test_compose_associative(a, b, c):
    close_pose(compose(compose(a, b), c), compose(a, compose(b, c)))


@settings(max_examples=200, deadline=None)
@given(pose)
def test_inverse_is_inverse(a):
    close_pose(compose(a, inverse(a)), np.zeros(3))
    close_pose(compose(inverse(a), a), np.zeros(3))
    close_pose(inverse(inverse(a)), a)


@settings(max_examples=200, deadline=None)
@given(pose, pose)
def test_between_roundtrip(a, b):
    close_pose(compose(a, between(a, b)), b)
    close_pose(between(a, b), compose(inverse(a), b))


@settings(max_examples=200, deadline=None)
@given(pose, pose)
def test_matrix_homomorphism(a, b):
    close_pose(from_matrix(to_matrix(a) @ to_matrix(b)), compose(a, b))


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, 7, elements=st.floats(-50, 50)))
def test_wrap_range(t):
    w = wrap_angle(t)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    assert np.allclose(np.cos(w), np.cos(t)) and np.allclose(np.sin(w), np.sin(t))


def test_known_answer():
    a = np.array([1.0, 2.0, np.pi / 2])
    b = np.array([1.0, 0.0, 0.0])
    assert np.allclose(compose(a, b), [1.0, 3.0, np.pi / 2])
    assert np.allclose(between(a, compose(a, b)), b)
    assert np.allclose(transform_points(a, np.array([[1.0, 0.0], [0.0, 1.0]])), [[1.0, 3.0], [0.0, 2.0]])


def test_broadcast_particles():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(1000, 3))
    u = np.array([0.3, -0.1, 0.2])
    out = compose(p, u)
    assert out.shape == (1000, 3)
    close_pose(out[17], compose(p[17], u))
    pts = rng.normal(size=(1000, 5, 2))
    assert transform_points(p, pts).shape == (1000, 5, 2)


def test_bad_shape():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        compose(np.zeros(2), np.zeros(3))
