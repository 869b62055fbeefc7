"""Quaternions (x, y, z, w) against scipy's rotations."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from proprioterrain._geometry import quat_inverse, quat_matrix, quat_mul, quat_rotate, rotate_inverse, yaw_quat


def test_product_rotation_inverse_and_matrix_match_scipy() -> None:
    rng = np.random.default_rng(0)
    a, b = Rotation.random(2, random_state=1)
    qa, qb = a.as_quat(), b.as_quat()  # scipy is scalar-last (x, y, z, w) too
    v = rng.normal(size=3)
    assert Rotation.from_quat(quat_mul(qa, qb)).approx_equal(a * b)
    np.testing.assert_allclose(quat_rotate(qa, v), a.apply(v), atol=1e-12)
    np.testing.assert_allclose(quat_rotate(quat_inverse(qa), v), a.inv().apply(v), atol=1e-12)
    np.testing.assert_allclose(quat_matrix(qa), a.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(yaw_quat(0.7), Rotation.from_euler("z", 0.7).as_quat(), atol=1e-12)


def test_rows_rotate_into_the_frame_of_unnormalised_orientations() -> None:
    rots = Rotation.random(5, random_state=2)
    v = np.random.default_rng(3).normal(size=(5, 3))
    q = rots.as_quat() * 3.0  # not unit: normalised first
    np.testing.assert_allclose(rotate_inverse(q, v), rots.inv().apply(v), atol=1e-12)
