"""2D, BEV and 3D IoU against hand-computed areas, in the devkit's box conventions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from objdepth_ros.geometry.cuboid import rotation_y
from objdepth_ros.geometry.iou import (
    bev_corners,
    bev_intersection_pairs,
    box_intersection_2d,
    iou_2d,
    iou_3d,
    iou_bev,
)


def test_iou_2d_hand_computed_numpy_and_torch():
    a = np.array([[0.0, 0.0, 10.0, 10.0], [0.0, 0.0, 2.0, 2.0]])
    b = np.array([[5.0, 5.0, 15.0, 15.0], [10.0, 0.0, 20.0, 10.0], [0.0, 0.0, 10.0, 10.0]])
    expected = np.array([[25 / 175, 0.0, 1.0], [0.0, 0.0, 4 / 100]])
    np.testing.assert_allclose(iou_2d(a, b), expected, atol=1e-12)
    np.testing.assert_allclose(box_intersection_2d(a, b), [[25, 0, 100], [0, 0, 4]])
    got = iou_2d(torch.tensor(a), torch.tensor(b))
    assert isinstance(got, torch.Tensor)
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-12)


def test_bev_corners_are_the_top_view_of_rotation_y():
    box = np.array([[1.0, 20.0, 4.0, 1.6, 0.7]])
    corners = bev_corners(box)[0]
    R = rotation_y(0.7)
    local = np.array([[2.0, 0, 0.8], [2.0, 0, -0.8], [-2.0, 0, -0.8], [-2.0, 0, 0.8]])
    cam = local @ R.T + [1.0, 0.0, 20.0]
    np.testing.assert_allclose(corners, cam[:, [0, 2]], atol=1e-12)


def test_bev_identical_disjoint_touching():
    a = np.array([[0.0, 10.0, 4.0, 2.0, 0.3]])
    np.testing.assert_allclose(iou_bev(a, a), [[1.0]], atol=1e-12)
    far = np.array([[30.0, 10.0, 4.0, 2.0, 0.3]])
    assert iou_bev(a, far)[0, 0] == 0.0
    # axis-aligned boxes sharing the edge x = 2 (ry = 0: length along x)
    left = np.array([[0.0, 0.0, 4.0, 2.0, 0.0]])
    right = np.array([[4.0, 0.0, 4.0, 2.0, 0.0]])
    assert abs(iou_bev(left, right)[0, 0]) < 1e-12
    # sharing only a corner
    corner = np.array([[4.0, 2.0, 4.0, 2.0, 0.0]])
    assert abs(iou_bev(left, corner)[0, 0]) < 1e-12


def test_bev_rotated_cases():
    rect = np.array([[0.0, 0.0, 4.0, 2.0, 0.0]])
    turned = np.array([[0.0, 0.0, 4.0, 2.0, np.pi / 2]])
    # a 4x2 rectangle and itself turned by 90 degrees share a 2x2 square: 4 / (8 + 8 - 4)
    np.testing.assert_allclose(iou_bev(rect, turned), [[1 / 3]], atol=1e-12)
    # a square turned by 90 degrees is the same square
    sq = np.array([[1.0, 5.0, 2.0, 2.0, 0.0]])
    sq90 = np.array([[1.0, 5.0, 2.0, 2.0, np.pi / 2]])
    np.testing.assert_allclose(iou_bev(sq, sq90), [[1.0]], atol=1e-12)
    # square vs itself at 45 degrees: octagon of area 8 (sqrt 2 - 1), IoU 1 / sqrt 2
    sq45 = np.array([[1.0, 5.0, 2.0, 2.0, np.pi / 4]])
    np.testing.assert_allclose(bev_intersection_pairs(sq, sq45), [8 * (np.sqrt(2) - 1)], atol=1e-12)
    np.testing.assert_allclose(iou_bev(sq, sq45), [[1 / np.sqrt(2)]], atol=1e-12)
    # rotation_y by pi is the same footprint
    np.testing.assert_allclose(iou_bev(rect, rect + [0, 0, 0, 0, np.pi]), [[1.0]], atol=1e-12)


def test_bev_partial_overlap_hand_computed():
    a = np.array([[0.0, 0.0, 4.0, 2.0, 0.0]])  # x in [-2, 2], z in [-1, 1]
    b = np.array([[1.0, 0.5, 4.0, 2.0, 0.0]])  # x in [-1, 3], z in [-0.5, 1.5]
    # intersection 3 x 1.5 = 4.5; union 8 + 8 - 4.5
    np.testing.assert_allclose(iou_bev(a, b), [[4.5 / 11.5]], atol=1e-12)
    # a unit square at the corner of a 45-degree diamond: diamond |x| + |z| <= 1 vs square [0, 1]^2
    diamond = np.array([[0.0, 0.0, np.sqrt(2), np.sqrt(2), np.pi / 4]])
    square = np.array([[0.5, 0.5, 1.0, 1.0, 0.0]])
    np.testing.assert_allclose(bev_intersection_pairs(diamond, square), [0.5], atol=1e-12)
    np.testing.assert_allclose(iou_bev(diamond, square), [[0.5 / 2.5]], atol=1e-12)


def test_bev_matrix_shape_and_symmetry():
    rng = np.random.default_rng(0)
    a = np.column_stack([rng.uniform(-3, 3, 6), rng.uniform(5, 10, 6), rng.uniform(1, 5, 6),
                         rng.uniform(1, 3, 6), rng.uniform(-np.pi, np.pi, 6)])
    b = a[:4] + rng.normal(0, 0.5, (4, 5))
    m = iou_bev(a, b)
    assert m.shape == (6, 4)
    np.testing.assert_allclose(m, iou_bev(b, a).T, atol=1e-12)
    assert np.all((m >= 0) & (m <= 1 + 1e-12))


def test_bev_area_matches_monte_carlo():
    rng = np.random.default_rng(1)
    a = np.array([[0.0, 0.0, 4.0, 1.8, 0.4]])
    b = np.array([[1.0, 0.6, 3.5, 2.2, -0.9]])
    pts = rng.uniform(-4, 4, (400_000, 2))

    def inside(box):
        c, s = np.cos(box[0, 4]), np.sin(box[0, 4])
        d = pts - box[0, :2]
        # invert the devkit rotation [[c, s], [-s, c]]
        lx = c * d[:, 0] - s * d[:, 1]
        lz = s * d[:, 0] + c * d[:, 1]
        return (np.abs(lx) <= box[0, 2] / 2) & (np.abs(lz) <= box[0, 3] / 2)

    mc = (inside(a) & inside(b)).mean() * 64
    assert abs(bev_intersection_pairs(a, b)[0] - mc) < 0.05


def test_iou_3d_geometric_centre_convention():
    # same footprint, heights 2 and 2 with centres 1 m apart (y down): y overlap 1 -> 1*8 / (16 + 16 - 8)
    a = np.array([[0.0, 1.0, 10.0, 4.0, 2.0, 2.0, 0.3]])
    b = np.array([[0.0, 2.0, 10.0, 4.0, 2.0, 2.0, 0.3]])
    np.testing.assert_allclose(iou_3d(a, b), [[8 / 24]], atol=1e-12)
    np.testing.assert_allclose(iou_3d(a, a), [[1.0]], atol=1e-12)
    stacked = np.array([[0.0, 3.0, 10.0, 4.0, 2.0, 2.0, 0.3]])  # touches a's bottom at y = 2
    assert abs(iou_3d(a, stacked)[0, 0]) < 1e-12
    # the BEV partial case with full height overlap keeps the BEV ratio of intersection to volumes
    c = np.array([[0.0, 0.0, 0.0, 4.0, 1.0, 2.0, 0.0]])
    d = np.array([[1.0, 0.0, 0.5, 4.0, 1.0, 2.0, 0.0]])
    np.testing.assert_allclose(iou_3d(c, d), [[4.5 / 11.5]], atol=1e-12)


def test_bad_shapes_raise_clear_errors():
    with pytest.raises(ValueError, match=r"\(N, 5\)"):
        iou_bev(np.zeros((3, 4)), np.zeros((2, 5)))
    with pytest.raises(ValueError, match=r"\(N, 7\)"):
        iou_3d(np.zeros((3, 7)), np.zeros((2, 6)))
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        iou_2d(np.zeros((3,)), np.zeros((2, 4)))
