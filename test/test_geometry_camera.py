"""Camera model: back-projection/projection round trips, hand-computed projections, the sampling grid."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.nn import functional

from objdepth_ros.geometry import camera
from objdepth_ros.geometry.se3 import make_transform

K = torch.tensor([[100.0, 0.0, 50.0], [0.0, 80.0, 30.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def test_project_hand_computed():
    points = torch.tensor([[[1.0], [2.0], [10.0]]], dtype=torch.float64)  # (B=1, 3, N=1)
    uv, z = camera.project(points, K)
    np.testing.assert_allclose(uv[0, :, 0].numpy(), [100 * 0.1 + 50, 80 * 0.2 + 30])
    assert z.item() == 10.0
    T = make_transform(torch.eye(3, dtype=torch.float64), torch.tensor([0.0, 0.0, 10.0], dtype=torch.float64))
    uv, z = camera.project(points, K, T[None])
    np.testing.assert_allclose(uv[0, :, 0].numpy(), [55.0, 38.0])
    assert z.item() == 20.0


def test_backproject_then_project_is_identity():
    H, W = 4, 6
    depth = torch.rand(2, 1, H, W, dtype=torch.float64) + 1
    pts = camera.backproject(depth, torch.linalg.inv(K))
    assert pts.shape == (2, 3, H * W)
    np.testing.assert_allclose(pts[:, 2].numpy(), depth.reshape(2, -1).numpy())
    uv, z = camera.project(pts, K.expand(2, 3, 3))
    grid = camera.pixel_grid(H, W, torch.float64)[:2]
    np.testing.assert_allclose(uv.numpy(), grid.expand(2, 2, H * W).numpy(), atol=1e-12)
    assert camera.backproject(depth, torch.linalg.inv(K), flatten=False).shape == (2, 3, H, W)
    with pytest.raises(ValueError, match=r"\(B, 1, H, W\)"):
        camera.backproject(depth[:, 0], torch.linalg.inv(K))


def test_pixel_grid_order():
    g = camera.pixel_grid(2, 3)
    np.testing.assert_array_equal(g[:, :4].numpy(), [[0, 1, 2, 0], [0, 0, 0, 1], [1, 1, 1, 1]])


def test_grid_normalisation_matches_align_corners_false():
    H, W = 5, 7
    uv = camera.pixel_grid(H, W, torch.float64)[None, :2]
    grid = camera.pixels_to_grid(uv, H, W)
    assert grid[0, 0, 0].tolist() == pytest.approx([-1 + 1 / W, -1 + 1 / H])
    assert grid[0, -1, -1].tolist() == pytest.approx([1 - 1 / W, 1 - 1 / H])
    image = torch.rand(1, 3, H, W, dtype=torch.float64)
    np.testing.assert_allclose(camera.sample(image, uv).numpy(), image.numpy(), atol=1e-14)  # integer = exact
    shifted = uv + torch.tensor([0.5, 0.0], dtype=torch.float64).reshape(1, 2, 1)  # halfway to the right
    out = camera.sample(image, shifted)
    np.testing.assert_allclose(out[..., :-1].numpy(), (0.5 * (image[..., :-1] + image[..., 1:])).numpy(), atol=1e-14)
    np.testing.assert_allclose(out[..., -1].numpy(), image[..., -1].numpy(), atol=1e-14)  # border padding
    ref = functional.grid_sample(image, grid, mode="bilinear", align_corners=camera.GRID_ALIGN_CORNERS)
    np.testing.assert_allclose(ref.numpy(), image.numpy(), atol=1e-14)


def test_in_view():
    uv = torch.tensor([[[0.0, 6.0, -0.1, 6.1, 3.0, 3.0], [0.0, 4.0, 2.0, 2.0, 4.5, 2.0]]])
    z = torch.tensor([[[1.0, 1.0, 1.0, 1.0, 1.0, -1.0]]])
    np.testing.assert_array_equal(camera.in_view(uv, z, 5, 7)[0, 0].numpy(), [1, 1, 0, 0, 0, 0])


def test_intrinsics_at_scale():
    np.testing.assert_allclose(camera.intrinsics_at_scale(K, 2).numpy(), [[25, 0, 12.5], [0, 20, 7.5], [0, 0, 1]])
    Kn = camera.intrinsics_at_scale(K.numpy(), 1)
    assert isinstance(Kn, np.ndarray) and Kn[0, 0] == 50
    np.testing.assert_allclose(camera.scale_intrinsics(K.numpy(), 0.5, 0.25)[1], [0, 20, 7.5])
    with pytest.raises(ValueError, match="scale"):
        camera.intrinsics_at_scale(K, -1)
