"""Training windows: resizing, static-camera skipping, flip conventions, colour jitter, cache, sampling."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import objdepth_ros.bag.readers as bag_module
from objdepth_ros.geometry.cuboid import rotation_y
from objdepth_ros.records import Frame, ObjectBox
from objdepth_ros.train.augment import AugmentConfig, JitterParams, color_jitter, flip_box, flip_intrinsics, mirror_pose
from objdepth_ros.train.frame_cache import FrameStore, load_bag_store
from objdepth_ros.train.windows import (
    StepSampler,
    WindowConfig,
    WindowDataset,
    collate_windows,
    object_net_inputs,
    select_windows,
)

K0 = np.array([[100.0, 0.0, 30.5], [0.0, 100.0, 20.0], [0.0, 0.0, 1.0]])


def make_frames(n=6, size=(64, 40), speeds=None, with_pose=True, seed=0):
    """A camera driving forward along z; frame i is a random texture (distinct per frame)."""
    rng = np.random.default_rng(seed)
    W, H = size
    speeds = [1.0] * n if speeds is None else speeds
    z, frames = 0.0, []
    for i in range(n):
        z += speeds[i]
        T = np.eye(4)
        T[2, 3] = z
        inst = np.zeros((H, W), np.uint16)
        inst[10:20, 5:15] = 7
        box = ObjectBox("Car", 7, np.array([-2.0, 1.0, 10.0]), np.array([4.0, 1.5, 1.8]), 0.3,
                        np.array([5.0, 10.0, 14.0, 19.0]), moving=True)
        frames.append(Frame(
            stamp_ns=i * 100_000_000, frame_id="cam", image=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
            K=K0.copy(), depth=np.full((H, W), 5.0, np.float32), instances=inst, objects=[box],
            T_odom_camera=T if with_pose else None,
        ))
    return frames


def test_store_resizes_images_masks_and_scales_intrinsics_and_boxes():
    store = FrameStore.from_frames(make_frames(3), size=(32, 10))
    assert store.images.shape == (3, 10, 32, 3) and store.instances.shape == (3, 10, 32)
    np.testing.assert_allclose(store.K[0], [[50.0, 0, 15.25], [0, 25.0, 5.0], [0, 0, 1]])
    np.testing.assert_allclose(store.objects[0][0].box2d, [2.5, 2.5, 7.0, 4.75])
    assert set(np.unique(store.instances)) == {0, 7}  # nearest: no blended ids


def test_static_camera_windows_are_skipped_from_odometry_and_from_image_change():
    speeds = [1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0]  # frame 2 sits where frame 1 was
    store = FrameStore.from_frames(make_frames(7, speeds=speeds), size=(64, 40))
    centres, skipped = select_windows(store, WindowConfig())
    assert list(centres) == [3, 4, 5] and skipped == {"gap": 0, "static": 2}  # t = 1, 2 touch the static pair

    frames = make_frames(7, with_pose=False)
    frames[2].image = frames[1].image.copy()
    store = FrameStore.from_frames(frames, size=(64, 40))
    assert store.poses is None
    assert list(select_windows(store, WindowConfig())[0]) == [3, 4, 5]


def test_windows_never_span_a_stamp_gap_and_unordered_stamps_fail_clearly():
    frames = make_frames(7)
    for f in frames[4:]:
        f.stamp_ns += 10**9
    store = FrameStore.from_frames(frames, size=(64, 40))
    centres, skipped = select_windows(store, WindowConfig())
    assert list(centres) == [1, 2, 5] and skipped["gap"] == 2
    frames[3].stamp_ns = 0
    with pytest.raises(ValueError, match="stamps do not increase at frame 3"):
        select_windows(FrameStore.from_frames(frames, size=(64, 40)), WindowConfig())


def test_flip_convention_cx_to_w_minus_1_minus_cx_matches_mirrored_pixels():
    W, H = 64, 40
    X = np.array([0.7, -0.3, 5.0])
    u, v = (K0 @ X / X[2])[:2]
    assert u == pytest.approx(44.5) and v == pytest.approx(14.0)
    img = np.zeros((H, W), np.float32)
    img[14, 44] = img[14, 45] = 1.0  # the point sits between pixel centres 44 and 45
    flipped = img[:, ::-1]
    Kf = flip_intrinsics(K0, W)
    assert Kf[0, 2] == pytest.approx(W - 1 - 30.5)
    uf, vf = (Kf @ (X * [-1, 1, 1]) / X[2])[:2]
    assert uf == pytest.approx(W - 1 - u) and vf == pytest.approx(v)
    assert flipped[14, int(np.floor(uf))] == 1.0 and flipped[14, int(np.ceil(uf))] == 1.0
    Kt = flip_intrinsics(torch.tensor(K0), W)
    np.testing.assert_allclose(Kt.numpy(), Kf)


def _corners(box: ObjectBox) -> np.ndarray:
    l, h, w = box.size
    c = np.array([[sx * l / 2, sy * h / 2, sz * w / 2] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return c @ rotation_y(box.rotation_y).T + box.center


def test_flipped_box_is_the_mirrored_cuboid_with_mirrored_heading_and_2d_box():
    box = ObjectBox("Car", 1, np.array([2.0, 1.0, 15.0]), np.array([4.0, 1.5, 1.7]), 2.8, np.array([10.0, 5, 20, 9]))
    fb = flip_box(box, 64)
    np.testing.assert_allclose(fb.center, [-2.0, 1.0, 15.0])
    assert fb.rotation_y == pytest.approx(np.pi - 2.8)
    np.testing.assert_allclose(fb.box2d, [43.0, 5, 53.0, 9])
    mirrored = _corners(box) * [-1, 1, 1]
    got = _corners(fb)
    d = np.linalg.norm(mirrored[:, None] - got[None], axis=-1)  # the same 8 corners, as a set
    assert np.allclose(d.min(1), 0, atol=1e-9) and np.allclose(d.min(0), 0, atol=1e-9)
    heading = rotation_y(box.rotation_y) @ [1, 0, 0]
    np.testing.assert_allclose(rotation_y(fb.rotation_y) @ [1, 0, 0], heading * [-1, 1, 1], atol=1e-12)
    # rotation_y - pi wraps back into [-pi, pi)
    assert flip_box(replace_ry(box, -3.0), 64).rotation_y == pytest.approx(np.pi + 3.0 - 2 * np.pi)


def replace_ry(box, ry):
    from dataclasses import replace

    return replace(box, rotation_y=ry)


def test_mirror_pose_matches_flip_box_and_mirrors_pose_changes_exactly():
    rng = np.random.default_rng(1)
    a = ObjectBox("Car", 1, np.array([2.0, 1.0, 15.0]), np.ones(3), 0.4, np.zeros(4))
    b = ObjectBox("Car", 1, np.array([1.0, 1.1, 13.0]), np.ones(3), 0.9, np.zeros(4))
    Lf = mirror_pose(a.pose())
    np.testing.assert_allclose(Lf[:3, :3], rotation_y(np.pi - 0.4), atol=1e-12)
    np.testing.assert_allclose(Lf[:3, 3], [-2.0, 1.0, 15.0])
    M = np.diag([-1.0, 1, 1, 1])
    change = mirror_pose(b.pose()) @ np.linalg.inv(mirror_pose(a.pose()))
    np.testing.assert_allclose(change, M @ b.pose() @ np.linalg.inv(a.pose()) @ M, atol=1e-12)
    Lt = torch.tensor(rng.normal(size=(2, 4, 4)), requires_grad=True)
    mirror_pose(Lt).sum().backward()
    assert Lt.grad is not None
    np.testing.assert_allclose(mirror_pose(Lt.detach()).numpy(), mirror_pose(Lt.detach().numpy()))


def test_color_jitter_matches_hand_values():
    img = np.array([[[1.0, 0.0, 0.0], [0.2, 0.4, 0.6]]], np.float32)
    bright = color_jitter(img, JitterParams(brightness=1.5))
    np.testing.assert_allclose(bright, [[[1.0, 0, 0], [0.3, 0.6, 0.9]]], atol=1e-6)
    grey = color_jitter(img, JitterParams(saturation=0.0))
    np.testing.assert_allclose(grey[0, 0], [0.299] * 3, atol=1e-6)
    np.testing.assert_allclose(color_jitter(img, JitterParams(hue=1 / 3))[0, 0], [0, 1, 0], atol=1e-5)
    mean = float((img @ [0.299, 0.587, 0.114]).mean())
    np.testing.assert_allclose(color_jitter(img, JitterParams(contrast=0.5)), 0.5 * img + 0.5 * mean, atol=1e-6)


def _dataset(frames=None, **aug):
    store = FrameStore.from_frames(frames or make_frames(6), size=(64, 40))
    return WindowDataset([store], WindowConfig(size=(64, 40)), AugmentConfig(**aug), seed=3)


def test_augmentation_is_deterministic_and_the_loss_images_stay_unjittered():
    ds = _dataset(flip_p=0.0, color_p=1.0)
    a, b, c = ds[5], ds[5], ds[6]  # 5 and 6 map to windows 1 and 2 (4 windows): different draws
    assert torch.equal(a["color_aug"], b["color_aug"])
    raw = torch.from_numpy(ds.stores[0].images[1:4].astype(np.float32) / 255).permute(0, 3, 1, 2)
    assert torch.equal(a["color"], raw)
    assert not torch.allclose(a["color_aug"], a["color"])
    assert not torch.equal(ds[1]["color_aug"], ds[5]["color_aug"])  # same window, next epoch: new draw
    assert c["color"].shape == (3, 3, 40, 64)


def test_jitter_parameters_are_shared_by_the_frames_of_a_window():
    frames = make_frames(6)
    for f in frames:
        f.image = frames[0].image.copy()
        # identical images, but keep the camera moving so the windows are not skipped
    ds = _dataset(frames, flip_p=0.0, color_p=1.0)
    item = ds[0]
    aug = item["color_aug"]
    assert not torch.equal(aug[0], item["color"][0])
    assert torch.equal(aug[0], aug[1]) and torch.equal(aug[1], aug[2])


def test_flipped_items_mirror_everything_and_object_net_sees_the_unflipped_unjittered_view():
    ds = _dataset(flip_p=1.0, color_p=1.0)
    item = ds[0]  # window 0: frames 0, 1, 2
    assert item["flipped"]
    raw = torch.from_numpy(ds.stores[0].images[0:3].astype(np.float32) / 255).permute(0, 3, 1, 2)
    assert torch.equal(item["color"], raw.flip(-1))
    assert item["K"][0, 2] == pytest.approx(63 - 30.5) and item["K_unflipped"][0, 2] == pytest.approx(30.5)
    assert item["instances"][1, 12, 63 - 5] == 7 and item["instances"][1, 12, 5] == 0
    box = item["boxes"][1][0]
    np.testing.assert_allclose(box.center, [2.0, 1.0, 10.0])
    np.testing.assert_allclose(box.box2d, [63 - 14, 10, 63 - 5, 19])
    T = item["T_gt"][0].numpy()  # camera 1 m further back at s = t-1: a point 10 m ahead at t is 11 m ahead
    np.testing.assert_allclose(T[:3, 3], [0, 0, 1.0], atol=1e-6)

    noflip = WindowDataset(ds.stores, ds.config, AugmentConfig(flip_p=0.0, color_p=1.0), seed=3)
    batch = collate_windows([item, noflip[1]])
    images, K = object_net_inputs(batch)
    # ObjectNet sees the frames as it was pretrained on them: unflipped and not colour-jittered
    assert torch.equal(images[0], raw) and torch.equal(images[1], batch["color"][1])
    assert not torch.allclose(batch["color_aug"][1], batch["color"][1])  # the networks' input was jittered
    assert K[0, 0, 2] == pytest.approx(30.5)


def test_cache_folder_streams_to_memory_mapped_npy_and_is_reused(tmp_path, monkeypatch):
    frames = make_frames(4)
    mem = FrameStore.from_frames(frames, size=(32, 20), source="drive")
    disk = FrameStore.from_frames(frames, size=(32, 20), source="drive", folder=tmp_path / "c")
    assert isinstance(disk.images, np.memmap) and isinstance(disk.depth, np.memmap)
    np.testing.assert_array_equal(disk.images, mem.images)
    np.testing.assert_array_equal(disk.instances, mem.instances)
    np.testing.assert_array_equal(disk.depth, mem.depth)
    np.testing.assert_array_equal(disk.K, mem.K)
    assert disk.objects[2][0].track_id == 7 and disk.source == "drive"
    assert not list(tmp_path.glob("*.tmp*"))

    calls = []
    monkeypatch.setattr(bag_module, "read_frames", lambda path: calls.append(path) or iter(frames))
    src = tmp_path / "drive.mcap"
    src.write_bytes(b"x")
    a = load_bag_store(src, (32, 20), tmp_path / "cache")
    b = load_bag_store(src, (32, 20), tmp_path / "cache")  # same bag, same size: no second decode
    assert len(calls) == 1 and isinstance(b.images, np.memmap)
    np.testing.assert_array_equal(a.images, mem.images)


def test_a_field_missing_in_a_later_frame_is_dropped_and_memory_is_bounded(tmp_path):
    frames = make_frames(4)
    frames[2].depth = None
    for folder in (None, tmp_path / "c"):
        store = FrameStore.from_frames(frames, size=(32, 20), folder=folder)
        assert store.depth is None and store.instances is not None
    with pytest.raises(ValueError, match="data.max_memory_mb.*data.cache_dir"):
        FrameStore.from_frames(make_frames(4), size=(64, 40), max_memory_mb=0.05)


def test_no_windows_gives_a_clear_error():
    store = FrameStore.from_frames(make_frames(6, speeds=[0.0] * 6), size=(64, 40))
    with pytest.raises(ValueError, match="no training windows.*static"):
        WindowDataset([store], WindowConfig(size=(64, 40)))


def test_step_sampler_is_rank_split_and_resumable():
    one = StepSampler(n=10, global_batch=4, steps=7, seed=2)
    ranks = [StepSampler(n=10, global_batch=4, steps=7, seed=2, rank=r, world=2) for r in (0, 1)]
    full = list(one)
    assert len(full) == 7 and all(len(b) == 4 for b in full)
    for k, batch in enumerate(full):
        assert list(ranks[0])[k] + list(ranks[1])[k] == batch
    assert list(StepSampler(n=10, global_batch=4, steps=7, seed=2, start_step=5)) == full[5:]
    epoch0 = [v for b in full[:2] for v in b]
    assert len(set(epoch0)) == 8 and all(v < 10 for v in epoch0)  # 2 steps per epoch, no repeats
    assert all(10 <= v < 20 for v in full[2] + full[3])  # epoch 1 is encoded in the virtual index
    with pytest.raises(ValueError, match="not divisible"):
        StepSampler(n=10, global_batch=3, steps=1, world=2)


def test_object_net_gets_its_own_resolution_unflipped_with_the_depth_inputs_intrinsics():
    frames = make_frames(6)
    small = FrameStore.from_frames(frames, size=(64, 40))
    big = FrameStore.from_frames(frames, size=(128, 80))
    ds = WindowDataset([small], WindowConfig(size=(64, 40)), AugmentConfig(flip_p=1.0, color_p=1.0), seed=3,
                       object_stores=[big])
    item = ds[0]
    assert item["flipped"] and item["color"].shape == (3, 3, 40, 64)
    sharp = torch.from_numpy(big.images[0:3].astype(np.float32) / 255).permute(0, 3, 1, 2)
    assert torch.equal(item["color_objects"], sharp)  # not flipped, not jittered, at 128x80
    images, K = object_net_inputs(collate_windows([item]))
    assert torch.equal(images[0], sharp) and K[0, 0, 2] == pytest.approx(30.5)  # K of the 64x40 depth input
    with pytest.raises(ValueError, match="same frames"):
        WindowDataset([small], WindowConfig(size=(64, 40)), object_stores=[FrameStore.from_frames(frames[:5],
                                                                                                size=(128, 80))])
