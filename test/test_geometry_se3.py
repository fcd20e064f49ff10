"""SE(3) conversions: known values, round trips, stability (and finite gradients) at 0 and pi."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from objdepth_ros.geometry import se3
from objdepth_ros.geometry.cuboid import rotation_y

ANGLES = [0.0, 1e-9, 1e-5, 1e-3, 0.5, 2.0, np.pi - 1e-6, np.pi - 1e-9]


def _axes(n: int, seed: int = 0) -> np.ndarray:
    a = np.random.default_rng(seed).normal(size=(n, 3))
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def test_axis_angle_known_rotations():
    Rz = se3.axis_angle_to_matrix(np.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(Rz @ np.array([1.0, 0, 0]), [0, 1, 0], atol=1e-15)
    for a in (-1.0, 0.3, 3.0):
        np.testing.assert_allclose(se3.axis_angle_to_matrix(np.array([0.0, a, 0.0])), rotation_y(a), atol=1e-15)
    np.testing.assert_array_equal(se3.axis_angle_to_matrix(np.zeros(3)), np.eye(3))


def test_axis_angle_round_trip_including_zero_and_pi():
    axes = _axes(len(ANGLES))
    aa = axes * np.array(ANGLES)[:, None]
    R = se3.axis_angle_to_matrix(aa)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-15)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    back = se3.matrix_to_axis_angle(R)
    # Near pi the vector is determined to ~1e-8 only (the rotation is, exactly).
    np.testing.assert_allclose(back[:-2], aa[:-2], atol=1e-12)
    np.testing.assert_allclose(se3.axis_angle_to_matrix(back), R, atol=1e-12)
    np.testing.assert_allclose(se3.rotation_angle(R), ANGLES, atol=1e-8)


def test_exactly_pi_either_sign():
    for axis in ([1.0, 0, 0], [0, 1.0, 0], _axes(1)[0]):
        R = se3.axis_angle_to_matrix(np.pi * np.asarray(axis))
        back = se3.matrix_to_axis_angle(R)
        assert abs(np.linalg.norm(back) - np.pi) < 1e-9
        assert min(np.abs(back - np.pi * np.asarray(axis)).max(), np.abs(back + np.pi * np.asarray(axis)).max()) < 1e-7


def test_quaternion_known_and_round_trip():
    q = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 degrees about z, (x, y, z, w)
    np.testing.assert_allclose(se3.quaternion_to_matrix(q), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    aa = _axes(len(ANGLES), 1) * np.array(ANGLES)[:, None]
    R = se3.axis_angle_to_matrix(aa)
    qs = se3.matrix_to_quaternion(R)
    assert (qs[:, 3] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(qs, axis=-1), 1.0, atol=1e-15)
    np.testing.assert_allclose(se3.quaternion_to_matrix(qs), R, atol=1e-14)
    np.testing.assert_allclose(se3.axis_angle_to_quaternion(aa), qs, atol=1e-12)
    np.testing.assert_allclose(se3.quaternion_to_matrix(-qs), R, atol=1e-14)  # q and -q: one rotation
    with pytest.raises(ValueError, match="zero norm"):
        se3.quaternion_to_matrix(np.zeros(4))


def test_gradients_finite_at_zero_and_near_pi():
    aa = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    R = se3.axis_angle_to_matrix(aa)
    (g,) = torch.autograd.grad(R[1, 0], aa)  # dR/d(aa) at 0 is the skew generator: R[1, 0] ~ +aa_z
    np.testing.assert_allclose(g.numpy(), [0, 0, 1], atol=1e-15)
    for angle in (0.0, 1e-7, np.pi - 1e-4):
        aa = torch.tensor(_axes(1, 2)[0] * angle, requires_grad=True)
        back = se3.matrix_to_axis_angle(se3.axis_angle_to_matrix(aa))
        (g,) = torch.autograd.grad(back.sum(), aa)
        assert torch.isfinite(g).all()
        np.testing.assert_allclose(g.numpy(), [1, 1, 1], atol=1e-5)  # the round trip is the identity map


def test_transforms_inverse_points_and_types():
    rng = np.random.default_rng(3)
    R = se3.axis_angle_to_matrix(rng.normal(size=(4, 3)))
    t = rng.normal(size=(4, 3))
    T = se3.make_transform(R, t)
    np.testing.assert_allclose(se3.invert_transform(T), np.linalg.inv(T), atol=1e-13)
    p = rng.normal(size=(4, 5, 3))
    np.testing.assert_allclose(se3.transform_points(T, p), np.einsum("bij,bnj->bni", R, p) + t[:, None], atol=1e-14)
    Tt = torch.as_tensor(T, dtype=torch.float32)
    out = se3.invert_transform(Tt)
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float32
    assert isinstance(se3.invert_transform(T), np.ndarray)
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 4\)"):
        se3.invert_transform(np.eye(3))
    # make_transform broadcasts one rotation over many translations
    assert se3.make_transform(np.eye(3), np.zeros((6, 3))).shape == (6, 4, 4)


def test_transform_from_parameters_monodepth2_convention():
    aa, t = np.array([0.0, 0.0, np.pi / 2]), np.array([1.0, 2.0, 3.0])
    M = se3.transform_from_parameters(aa, t)
    np.testing.assert_allclose(M[:3, :3] @ [1, 0, 0] + M[:3, 3], [1, 3, 3], atol=1e-15)  # rotate, then translate
    Minv = se3.transform_from_parameters(aa, t, invert=True)
    np.testing.assert_allclose(Minv @ M, np.eye(4), atol=1e-15)
