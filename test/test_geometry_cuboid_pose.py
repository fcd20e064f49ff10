"""Object poses from cuboids: L = [R_y(ry) | centre], KITTI label <-> pose, differentiability."""

from __future__ import annotations

import numpy as np
import torch

from objdepth_ros.geometry import cuboid
from objdepth_ros.records import ObjectBox


def test_object_pose_matches_objectbox_and_maps_object_axes():
    box = ObjectBox("Car", 3, np.array([2.0, 1.0, 15.0]), np.array([4.0, 1.5, 1.8]), 0.7, np.zeros(4))
    L = cuboid.object_pose(box.center, box.rotation_y)
    np.testing.assert_allclose(L, box.pose(), atol=1e-15)
    # Front of the car (object +x, l/2 away) at ry = 0 lies at +x in the camera; at ry = pi/2 at -z.
    np.testing.assert_allclose(cuboid.object_pose(np.zeros(3), 0.0) @ [2, 0, 0, 1], [2, 0, 0, 1])
    np.testing.assert_allclose(cuboid.object_pose(np.zeros(3), np.pi / 2) @ [2, 0, 0, 1], [0, 0, -2, 1], atol=1e-15)


def test_kitti_label_round_trip():
    size = np.array([[4.0, 1.5, 1.8], [0.8, 1.7, 0.6]])  # (l, h, w)
    location = np.array([[2.0, 1.6, 15.0], [-3.0, 1.7, 8.0]])  # bottom-face centres
    ry = np.array([-3.0, 1.2])
    L = cuboid.pose_from_kitti_label(location, size, ry)
    np.testing.assert_allclose(L[:, :3, 3], location - np.array([[0, 0.75, 0], [0, 0.85, 0]]))
    loc_back, ry_back = cuboid.kitti_label_from_pose(L, size)
    np.testing.assert_allclose(loc_back, location, atol=1e-15)
    np.testing.assert_allclose(ry_back, ry, atol=1e-15)


def test_object_pose_batched_and_differentiable():
    center = torch.randn(2, 3, 3, dtype=torch.float64, requires_grad=True)
    ry = torch.randn(2, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(cuboid.object_pose, (center, ry))
    L = cuboid.object_pose(center, 0.25)  # scalar angle broadcast over the batch
    assert L.shape == (2, 3, 4, 4) and L.dtype == torch.float64


def test_wrap_angle_is_one_rule_for_floats_arrays_and_tensors():
    import math

    import pytest

    from objdepth_ros.geometry.angles import wrap_angle

    values = [-3 * math.pi, -math.pi, -0.5, 0.0, math.pi - 1e-9, math.pi, 2.5 * math.pi]
    want = [-math.pi, -math.pi, -0.5, 0.0, math.pi - 1e-9, -math.pi, 0.5 * math.pi]
    for v, w in zip(values, want):
        assert isinstance(wrap_angle(v), float) and wrap_angle(v) == pytest.approx(w, abs=1e-12)
    np.testing.assert_allclose(wrap_angle(np.array(values)), want, atol=1e-12)
    t = wrap_angle(torch.tensor(values, dtype=torch.float64))
    assert isinstance(t, torch.Tensor)
    np.testing.assert_allclose(t.numpy(), want, atol=1e-12)
    # torch's % is torch.remainder (the sign of the divisor), as the anchors' old torch-only copy used
    assert torch.equal(t, torch.remainder(torch.tensor(values, dtype=torch.float64) + math.pi, 2 * math.pi) - math.pi)
