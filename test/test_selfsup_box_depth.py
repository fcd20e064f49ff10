"""The scale target from object depth: where each pixel's ray enters its detected cuboid (against the
synthetic renderer's exact depth of its box-shaped cars, and by hand), the median depth ratio, the box-depth
loss on the warped objects' pixels, and which boxes the image border cuts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from objdepth_ros.geometry.cuboid import object_pose
from objdepth_ros.geometry.intrinsics import scale_intrinsics
from objdepth_ros.selfsup.motion import (
    _pixel_rays,
    _ray_entry_depth,
    cuboid_depth,
    cuboids_in_view,
    depth_scale_factor,
    object_depth_loss,
    render_cuboids,
    select_slots,
)
from objdepth_ros.synth.config import SynthConfig, config_from_dict
from objdepth_ros.synth.world import generate_drive

F64 = torch.float64
K = torch.tensor([[100.0, 0, 64], [0, 100.0, 32], [0, 0, 1]], dtype=F64)


def _one_box(center, ry, size=(4.0, 1.5, 2.0), hw=(64, 128)):
    L = object_pose(torch.tensor([center], dtype=F64), torch.tensor([ry], dtype=F64))[None]
    slot = torch.ones(1, *hw, dtype=torch.long)
    return cuboid_depth(L, torch.tensor([[size]], dtype=F64), K[None], slot)[0, 0]


def test_ray_enters_the_box_at_its_near_face_by_hand():
    # ry = 0: the box's length along the camera x, its width (2 m) along z: the near face at z = 10 - 1
    d = _one_box([0.0, 0.0, 10.0], 0.0)
    assert d[32, 64].item() == pytest.approx(9.0, abs=1e-12)
    # turned by 90 degrees the 4 m length points along z: near face at 10 - 2
    assert _one_box([0.0, 0.0, 10.0], np.pi / 2)[32, 64].item() == pytest.approx(8.0, abs=1e-12)
    # rays past the box miss it (NaN); the face is flat, so every hit on it has depth 9
    assert torch.isnan(d[0, 0]) and torch.isnan(d[32, 127])
    hits = d[torch.isfinite(d)]
    assert hits.numel() > 100 and torch.allclose(hits.min(), torch.tensor(9.0, dtype=F64))


def _frames_with_boxes(keep):
    """Frames of a 3-frame 192x64 synthetic drive with their cars that `keep` accepts: (frame, boxes, L, size)."""
    cfg = SynthConfig()
    cfg.frames = 3
    cfg.camera.width, cfg.camera.height = 192, 64
    for frame in generate_drive(cfg, 3):
        boxes = [o for o in frame.objects if o.track_id > 0 and keep(frame, o)]
        if boxes:
            L = torch.stack([torch.from_numpy(o.pose()) for o in boxes])
            yield frame, boxes, L, torch.tensor(np.stack([o.size for o in boxes]))


def test_cuboid_depth_of_the_true_boxes_is_the_rendered_depth_of_the_cars():
    checked = 0
    for frame, boxes, L, size in _frames_with_boxes(lambda f, o: (f.instances == o.track_id).any()):
        L, size = L[None], size[None]
        slot = torch.zeros(1, *frame.instances.shape, dtype=torch.long)
        for i, o in enumerate(boxes):
            slot[0][torch.from_numpy(frame.instances.astype(np.int64)) == o.track_id] = i + 1
        d = cuboid_depth(L, size, torch.from_numpy(frame.K)[None], slot)[0, 0].numpy()
        gt = frame.depth
        m = (slot[0].numpy() > 0) & np.isfinite(d) & np.isfinite(gt)
        assert m.sum() > 0.95 * (slot[0].numpy() > 0).sum()  # nearly every car pixel's ray meets its box
        rel = np.abs(d[m] / gt[m] - 1)
        # labels are yaw-only boxes while the camera also pitches and rolls a little (its jitter), which moves
        # the depth by 1e-4, and more on the few silhouette pixels where a ray grazes a corner
        assert np.median(rel) < 5e-4 and np.percentile(rel, 99) < 2e-3, (np.median(rel), np.percentile(rel, 99))
        checked += int(m.sum())
    assert checked > 100


def test_depth_scale_factor_is_the_median_over_objects_of_their_median_ratio():
    box_depth = torch.full((1, 1, 4, 8), 10.0, dtype=F64)
    slot = torch.zeros(1, 4, 8, dtype=torch.long)
    slot[0, :, :4], slot[0, :, 4:6], slot[0, :, 6:] = 1, 2, 3
    depth = torch.full((1, 1, 4, 8), 5.0, dtype=F64)  # object 1: ratio 2
    depth[..., 4:6] = 10.0 / 3  # object 2: ratio 3
    depth[..., 6:] = 1.0  # object 3: ratio 10, but only 8 pixels
    k, n = depth_scale_factor(depth, box_depth, slot, 3, min_pixels=8)
    assert n == 3 and k.item() == pytest.approx(3.0)
    k, n = depth_scale_factor(depth, box_depth, slot, 3, min_pixels=9)
    assert n == 1 and k.item() == pytest.approx(2.0)  # objects 2 and 3 have too few pixels
    k, n = depth_scale_factor(depth, box_depth * float("nan"), slot, 3)
    assert n == 0 and k.item() == 1.0


def test_select_slots_leaves_out_objects_whose_pixels_then_count_for_none():
    box_depth = torch.full((2, 1, 4, 8), 10.0, dtype=F64)
    slot = torch.zeros(2, 4, 8, dtype=torch.long)
    slot[:, :, :4], slot[:, :, 4:6], slot[:, :, 6:] = 1, 2, 3
    depth = torch.full((2, 1, 4, 8), 5.0, dtype=F64)  # ratios: object 1 2, object 2 3, object 3 10
    depth[..., 4:6], depth[..., 6:] = 10.0 / 3, 1.0
    keep = torch.tensor([[True, False, False], [False, True, True]])
    picked = select_slots(slot, keep)
    assert picked[0].unique().tolist() == [0, 1] and picked[1].unique().tolist() == [0, 2, 3]
    assert torch.equal(picked[1][slot[1] != 1], slot[1][slot[1] != 1])  # kept objects keep their pixels
    k, n = depth_scale_factor(depth, box_depth, picked, 3, min_pixels=8)
    assert n == 3 and k.item() == pytest.approx(3.0)  # 2 (sample 0) and 3, 10 (sample 1)
    k, n = depth_scale_factor(depth, box_depth, select_slots(slot, torch.zeros(2, 3, dtype=torch.bool)), 3)
    assert n == 0 and k.item() == 1.0


def test_render_cuboids_keeps_the_nearest_box_where_two_overlap():
    poses = object_pose(torch.tensor([[0.0, 0.0, 10.0], [4.0, 0.0, 20.0]], dtype=F64), torch.zeros(2, dtype=F64))
    size = torch.tensor([[4.0, 1.5, 2.0], [4.0, 1.5, 2.0]], dtype=F64)
    depth, slot = render_cuboids(poses, size, K, 64, 128)
    assert depth[32, 64].item() == pytest.approx(9.0, abs=1e-12) and slot[32, 64].item() == 1  # the near box
    # the far box spans u 74.5..95.6 on row 32, the near one 41.8..86: where both are, the near one wins
    assert slot[32, 80].item() == 1 and slot[32, 90].item() == 2
    assert torch.allclose(depth[slot == 2], torch.tensor(19.0, dtype=F64))
    assert slot[0, 0].item() == 0 and torch.isnan(depth[0, 0])
    # alone, each box renders as cuboid_depth does on its own slot
    alone, _ = render_cuboids(poses[1:], size[1:], K, 64, 128)
    assert torch.equal(torch.isfinite(alone), torch.isfinite(_one_box([4.0, 0.0, 20.0], 0.0)))
    empty, none = render_cuboids(poses[:0], size[:0], K, 64, 128)
    assert torch.isnan(empty).all() and not none.any()


def test_render_cuboids_of_the_true_boxes_is_the_rendered_depth_where_a_car_is_in_front():
    checked = 0
    for frame, boxes, L, size in _frames_with_boxes(lambda f, o: o.center[2] > 1.0):
        depth, slot = render_cuboids(L, size, torch.from_numpy(frame.K), *frame.instances.shape)
        ids = np.array([0] + [o.track_id for o in boxes])[slot.numpy()]
        car = (slot.numpy() > 0) & (frame.instances == ids) & np.isfinite(frame.depth)
        # where the nearest box's car is what the camera sees, the box gives that car's exact depth
        rel = np.abs(depth.numpy()[car] / frame.depth[car] - 1)
        assert np.median(rel) < 5e-4, np.median(rel)
        # and the nearest box is the car the camera sees on nearly all of the pixels of a car
        seen = np.isin(frame.instances, [o.track_id for o in boxes]) & (slot.numpy() > 0)
        assert car.sum() > 0.9 * seen.sum()
        checked += int(car.sum())
    assert checked > 100


def _render_every_pixel(L, size, K, height, width):
    """The z-buffer by brute force: every box tested on every pixel's ray (render_cuboids' reference)."""
    near = _ray_entry_depth(L[:, None], size[:, None] / 2, _pixel_rays(K, height, width, F64)[None])  # (N, HW)
    depth, nearest = torch.where(torch.isnan(near), torch.inf, near).min(0)
    hit = torch.isfinite(depth)
    return (torch.where(hit, depth, torch.nan).reshape(height, width),
            torch.where(hit, nearest + 1, 0).reshape(height, width))


def test_render_cuboids_tests_each_box_only_where_it_can_be_and_draws_the_same():
    """Boxes in view, half out of it, beside and behind the camera, and one around it: the windowed z-buffer
    equals testing every box on every pixel."""
    g = torch.Generator().manual_seed(3)
    centres = torch.cat([torch.rand(12, 3, generator=g, dtype=F64) * torch.tensor([40.0, 4.0, 40.0], dtype=F64)
                         - torch.tensor([20.0, 2.0, 5.0], dtype=F64),
                         torch.tensor([[0.0, 0.0, 0.5], [9.0, 0.0, 10.0]], dtype=F64)])  # around us; at the edge
    poses = object_pose(centres, torch.rand(14, generator=g, dtype=F64) * 6.0 - 3.0)
    size = torch.tensor([[4.0, 1.5, 2.0]], dtype=F64).repeat(14, 1)
    depth, slot = render_cuboids(poses, size, K, 64, 128)
    want_depth, want_slot = _render_every_pixel(poses, size, K, 64, 128)
    assert torch.equal(slot, want_slot)
    assert torch.equal(torch.isnan(depth), torch.isnan(want_depth))
    assert torch.equal(depth[slot > 0], want_depth[want_slot > 0])
    assert (slot > 0).sum() > 500 and len(slot.unique()) > 5  # the check saw several boxes, not an empty image


def test_render_cuboids_on_every_other_pixel_is_the_full_render_there():
    """The runtime's scale fit on every k-th pixel (perception.fit_pixels) renders with K / k: pixel (u, v) of
    that map is pixel (k u, k v) of the full one, exactly."""
    poses = object_pose(torch.tensor([[0.0, 0.0, 10.0], [4.0, 0.0, 20.0], [-6.0, 0.5, 14.0]], dtype=F64),
                        torch.tensor([0.0, 0.7, -1.1], dtype=F64))
    size = torch.tensor([[4.0, 1.5, 2.0]], dtype=F64).repeat(3, 1)
    full_depth, full_slot = render_cuboids(poses, size, K, 64, 128)
    depth, slot = render_cuboids(poses, size, scale_intrinsics(K, 0.5, 0.5), 32, 64)
    assert torch.equal(slot, full_slot[::2, ::2]) and (slot > 0).sum() > 100
    torch.testing.assert_close(depth, full_depth[::2, ::2], rtol=1e-12, atol=0.0, equal_nan=True)


def test_object_depth_loss_is_the_mean_log_error_on_the_box_pixels_only():
    depth = torch.full((1, 1, 2, 3), 10.0, dtype=F64, requires_grad=True)
    box = torch.full((1, 1, 2, 3), float("nan"), dtype=F64)
    box[0, 0, 0, 0], box[0, 0, 1, 2] = 20.0, 5.0  # twice as far, half as far: |log 2| each
    loss = object_depth_loss(depth, box, 0.3)
    assert float(loss.detach()) == pytest.approx(0.3 * np.log(2.0))
    loss.backward()
    grad = depth.grad[0, 0]
    # d/dD of 0.3 / 2 * |log D - log B| = 0.15 sign(log D - log B) / D, and nothing off the boxes
    assert float(grad[0, 0]) == pytest.approx(-0.15 / 10.0) and float(grad[1, 2]) == pytest.approx(0.15 / 10.0)
    assert int((grad != 0).sum()) == 2
    none = object_depth_loss(depth, torch.full_like(box, float("nan")), 0.3)
    assert float(none.detach()) == 0.0 and none.requires_grad


def test_object_depth_weight_is_checked():
    from objdepth_ros.train.config import TrainConfig

    with pytest.raises(ValueError, match=r"loss.object_depth_weight must be >= 0 \(0: off, the paper\), got -1"):
        TrainConfig.from_dict({"loss": {"object_depth_weight": -1.0}}).validate()


def _pose(x, z, ry=0.0):
    return object_pose(torch.tensor([x, 0.0, z], dtype=F64), torch.tensor(ry, dtype=F64))


def test_cuboids_in_view_by_hand_at_the_border_and_behind_the_camera():
    # 128 x 64 image, f 100, c (64, 32); a 4 x 1.5 x 2 box at z 10, ry 0: its near right corner (x + 2, z 9)
    # projects to u = 64 + 100 (x + 2) / 9, which meets the image's right edge u = 127.5 at x = 3.715; its near
    # left one meets the left edge u = -0.5 at x = -3.805 (pixel centres 0..127: the edges are not symmetric)
    size = torch.tensor([4.0, 1.5, 2.0], dtype=F64)
    L = torch.stack([_pose(0.0, 10.0), _pose(3.70, 10.0), _pose(3.73, 10.0), _pose(-3.79, 10.0), _pose(-3.82, 10.0),
                     _pose(0.0, 1.0), _pose(0.0, -10.0)])
    got = cuboids_in_view(L, size.expand(7, 3), K, 64, 128)
    assert got.tolist() == [True, True, False, True, False, False, False]  # z = 0 and behind the camera: cut
    # below the image: the bottom face at y 0.75 projects to v = 32 + 75 / 9; a box lowered until it passes 63.5
    low = object_pose(torch.tensor([0.0, 3.0, 10.0], dtype=F64), torch.tensor(0.0, dtype=F64))
    assert cuboids_in_view(low[None], size[None], K, 64, 128).tolist() == [False]  # 32 + 100 * 3.75 / 9 = 73.7


def test_cuboids_in_view_takes_one_intrinsics_per_sample():
    size = torch.tensor([4.0, 1.5, 2.0], dtype=F64).expand(2, 2, 3)
    L = torch.stack([torch.stack([_pose(0.0, 10.0), _pose(3.70, 10.0)])] * 2)  # (B 2, N 2)
    wide = K.clone()
    wide[0, 0] = 50.0  # half the focal length: the second box is inside in sample 1
    narrow = K.clone()
    narrow[0, 0] = 200.0  # twice: it leaves the image
    got = cuboids_in_view(L, size, torch.stack([wide, narrow]), 64, 128)
    assert got.tolist() == [[True, True], [True, False]]


def test_cuboids_in_view_are_the_synthetic_world_s_untruncated_cars():
    """Against the renderer's own truncation (the share of a car's projection outside the image): in view
    exactly where it is 0, over every car of a drive in front of the camera."""
    frames = list(generate_drive(config_from_dict({"frames": 16, "camera": {"width": 320, "height": 96}}), 3))
    n_cut = 0
    for f in frames:
        cars = [o for o in f.objects if 2.0 < o.center[2] < 60.0]
        L = torch.from_numpy(np.stack([o.pose() for o in cars]))
        size = torch.from_numpy(np.stack([o.size for o in cars]))
        got = cuboids_in_view(L, size, torch.from_numpy(f.K), 96, 320)
        assert got.tolist() == [o.truncation == 0 for o in cars]
        n_cut += int((~got).sum())
    assert n_cut >= 10  # the drive has cut cars to tell apart
