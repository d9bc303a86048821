"""Quaternion helpers agree with scipy and with their own algebra."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from place_addon.core import quat

RNG = np.random.default_rng(20261214)


def random_quats(*shape):
    return quat.from_scipy(Rotation.random(int(np.prod(shape)), random_state=7)).reshape(shape + (4,))


def same_rotation(a, b, atol=1e-12):
    assert_allclose(np.abs(np.sum(a * b, axis=-1)), 1.0, atol=atol)


def test_mul_matches_scipy_composition():
    a, b = random_quats(50), random_quats(50)[::-1]
    expected = (quat.to_scipy(a) * quat.to_scipy(b))
    same_rotation(quat.mul(a, b), quat.from_scipy(expected))


def test_rotate_matches_matrix_and_broadcasts():
    q = random_quats(4, 3)
    v = RNG.normal(size=(4, 3, 3))
    expected = np.einsum("...ij,...j->...i", quat.to_matrix(q), v)
    assert_allclose(quat.rotate(q, v), expected, atol=1e-12)
    # One vector against many rotations.
    assert quat.rotate(q, np.array([1.0, 0.0, 0.0])).shape == (4, 3, 3)


def test_inverse_undoes_rotation():
    q = random_quats(20)
    v = RNG.normal(size=(20, 3))
    assert_allclose(quat.rotate(quat.inv(q), quat.rotate(q, v)), v, atol=1e-12)


def test_matrix_round_trip():
    q = random_quats(30)
    same_rotation(quat.from_matrix(quat.to_matrix(q)), q)


@pytest.mark.parametrize("order", ["ZYX", "XYZ", "YXZ", "ZXY"])
def test_euler_round_trip_and_intrinsic_meaning(order):
    q = random_quats(25)
    same_rotation(quat.from_euler(quat.to_euler(q, order), order), q)
    angles = RNG.uniform(-np.pi, np.pi, size=3)
    axes = {"X": [1, 0, 0], "Y": [0, 1, 0], "Z": [0, 0, 1]}
    composed = quat.identity()
    for axis, a in zip(order, angles):
        composed = quat.mul(composed, quat.from_axis_angle(axes[axis], a))
    same_rotation(quat.from_euler(angles, order), composed)


def test_slerp_endpoints_midpoint_and_shortest_arc():
    a, b = random_quats(10), random_quats(10)[::-1]
    same_rotation(quat.slerp(a, b, 0.0), a)
    same_rotation(quat.slerp(a, b, 1.0), b)
    mid = quat.slerp(a, b, 0.5)
    assert_allclose(quat.angle(a, mid), quat.angle(mid, b), atol=1e-9)
    # -b is the same rotation: slerp must not take the long way round.
    same_rotation(quat.slerp(a, -b, 0.5), mid)


def test_make_continuous_removes_sign_flips():
    q = quat.from_axis_angle([0, 0, 1], np.linspace(0, 6 * np.pi, 200))
    flipped = q * np.where(RNG.random(200) < 0.5, -1.0, 1.0)[:, None]
    fixed = quat.make_continuous(flipped)
    assert np.all(np.sum(fixed[1:] * fixed[:-1], axis=-1) > 0)
    same_rotation(fixed, q)


def test_between_maps_directions_including_antiparallel():
    u = RNG.normal(size=(40, 3))
    v = RNG.normal(size=(40, 3))
    v[0] = -u[0]
    q = quat.between(u, v)
    un = u / np.linalg.norm(u, axis=-1, keepdims=True)
    vn = v / np.linalg.norm(v, axis=-1, keepdims=True)
    assert_allclose(quat.rotate(q, un), vn, atol=1e-9)


def test_yaw_helpers_follow_ccw_from_plus_x():
    # A character whose forward axis is -Y, turned by +90° about Z, faces +X: heading 0.
    q = quat.from_yaw(np.pi / 2)
    assert_allclose(quat.yaw_of(q, [0.0, -1.0, 0.0]), 0.0, atol=1e-12)
    assert_allclose(quat.yaw_of(quat.identity(), [0.0, -1.0, 0.0]), -np.pi / 2, atol=1e-12)


def test_log_exp_round_trip():
    q = random_quats(30)
    same_rotation(quat.exp(quat.log(q)), q)
    assert_allclose(np.linalg.norm(quat.log(q), axis=-1), quat.angle(quat.identity(30), q), atol=1e-9)
