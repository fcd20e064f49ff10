"""The self-supervision core on drives of the synthetic world, against its exact ground truth.

Drives are 320x96 with the default scene (parked cars, oncoming and same-direction traffic, cars at the ego
speed); target frame 3, source frame 4 (and 2). Poses are the renderer's exact ones: T_t->s from the
odometry, object poses L from `SynthWorld.truth` (which include the camera's pitch and roll).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from objdepth_ros.selfsup.association import associate
from objdepth_ros.selfsup.losses import photometric_error
from objdepth_ros.selfsup.motion import scale_loss, static_test
from objdepth_ros.selfsup.warp import slot_map_from_instances, synthesize_view
from objdepth_ros.synth.world import SynthConfig, SynthWorld

SEEDS = (0, 1, 3)
W, H = 320, 96
DT = torch.float64


def _config(frames: int = 6, filter_px: float | None = None) -> SynthConfig:
    """The default scene at W x H; `filter_px=0` turns texture anti-aliasing off (point sampling)."""
    cfg = SynthConfig(frames=frames)
    cfg.camera.width, cfg.camera.height = W, H
    if filter_px is not None:
        cfg.textures.filter_px = filter_px
    return cfg


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float64))


def _pair(world: SynthWorld, kt: int, ks: int) -> dict:
    """Tensors of one target/source pair with exact T_t->s and the poses of the cars seen in both."""
    ft, fs = world.render(kt), world.render(ks)
    tt, ts = world.truth(kt), world.truth(ks)
    in_source = {int(i): j for j, i in enumerate(ts.track_ids)}
    in_target = {int(i): j for j, i in enumerate(tt.track_ids)}
    ids = [o.track_id for o in ft.objects if o.track_id in in_source]
    L_t = _t(np.stack([tt.T_camera_objects[in_target[i]] for i in ids]))[None]
    L_s = _t(np.stack([ts.T_camera_objects[in_source[i]] for i in ids]))[None]
    ids_t = torch.tensor([ids])
    valid = torch.ones_like(ids_t, dtype=torch.bool)
    instances = torch.as_tensor(ft.instances.astype(np.int64))[None]
    return dict(
        target_frame=ft, source_frame=fs, ids=ids,
        moving=[bool(tt.moving[in_target[i]]) for i in ids],
        target=_t(ft.image / 255.0).permute(2, 0, 1)[None], source=_t(fs.image / 255.0).permute(2, 0, 1)[None],
        depth=_t(np.nan_to_num(ft.depth, nan=1e4))[None, None],  # sky: far enough to move with rotation only
        sky=torch.as_tensor(np.isnan(ft.depth)), K=_t(ft.K)[None],
        T=_t(np.linalg.inv(fs.T_odom_camera) @ ft.T_odom_camera)[None],
        L_t=L_t, L_s=L_s, valid=valid, instances=instances, slot=slot_map_from_instances(instances, ids_t, valid),
    )


@pytest.fixture(scope="module")
def pairs() -> dict[int, dict]:
    """Target 3 with source 4, per seed."""
    return {seed: _pair(SynthWorld(_config(), seed), 3, 4) for seed in SEEDS}


@pytest.fixture(scope="module")
def previous_pairs() -> dict[int, dict]:
    """Target 3 with source 2, per seed."""
    return {seed: _pair(SynthWorld(_config(), seed), 3, 2) for seed in SEEDS}


def _warps(p: dict):
    cam = synthesize_view(p["source"], p["depth"], p["K"], p["T"])
    obj = synthesize_view(p["source"], p["depth"], p["K"], p["T"], p["L_t"], p["L_s"], p["valid"], p["slot"])
    return cam, obj


def test_object_warp_reproduces_the_renderer_exactly():
    """Where the object-aware warp sends a target pixel, the renderer sees the same surface point.

    With point-sampled textures (`filter_px=0`) a surface point has exactly one colour in every frame, so
    the colours must agree to float precision; prefiltered textures depend on each ray's footprint."""
    for seed in SEEDS:
        world = SynthWorld(_config(filter_px=0.0), seed)
        p = _pair(world, 3, 4)
        _, obj = _warps(p)
        uv = obj.uv[0].numpy()
        seen = world.cast(4, uv[0], uv[1])
        checked = obj.valid[0, 0].numpy() & ~p["sky"].numpy()
        same_surface = (seen["instance"].reshape(H, W) == p["target_frame"].instances) & checked
        rgb_t = world.cast(3, *np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float)))["rgb"]
        diff = np.abs(seen["rgb"].reshape(H, W, 3) - rgb_t).max(-1)
        cars = same_surface & (p["target_frame"].instances > 0)
        assert same_surface.sum() > 0.95 * checked.sum()  # the rest: disocclusions
        assert np.median(diff[same_surface]) < 1e-6
        # Cars land on themselves; their shading changes by < 1e-3 as they follow the road's bends.
        assert np.mean(diff[cars] < 1e-3) > 0.97


def test_object_aware_view_matches_moving_cars_like_background(pairs):
    """Mean pe (0.85 SSIM + 0.15 L1) with exact depth and poses, seeds 0, 1, 3, anti-aliased textures
    (measured): background 0.035 / 0.023 / 0.021; moving-car pixels, object-aware 0.029 / 0.023 / 0.045,
    inside the cars (1 px from their outline, where bilinear sampling does not mix car and background)
    0.022 / 0.009 / 0.026; the same pixels with the camera-only warp 0.204 / 0.209 / 0.268.
    (Point-sampled textures: background 0.18, movers 0.10-0.15 vs camera-only 0.28-0.32.)"""
    for seed, p in pairs.items():
        cam, obj = _warps(p)
        pe_cam = photometric_error(cam.image, p["target"])[0, 0]
        pe_obj = photometric_error(obj.image, p["target"])[0, 0]
        movers = torch.zeros(H, W, dtype=torch.bool)
        for i, m in zip(p["ids"], p["moving"]):
            movers |= (p["instances"][0] == i) & m
        both = obj.valid[0, 0] & cam.valid[0, 0]
        movers &= both
        inside = torch.nn.functional.max_pool2d(-movers[None, None].double(), 3, 1, 1)[0, 0] > -0.5
        inside = ~inside & movers  # movers whose 3x3 neighbourhood is all mover pixels
        background = (p["instances"][0] == 0) & ~p["sky"] & both
        assert inside.sum() > 300, f"seed {seed}: drive has too few moving-car pixels to test"
        bg, mov_obj, mov_cam = pe_obj[background].mean(), pe_obj[inside].mean(), pe_cam[inside].mean()
        assert mov_obj < 1.5 * bg, f"seed {seed}: object-aware {mov_obj:.3f} vs background {bg:.3f}"
        assert mov_cam > 4.0 * mov_obj, f"seed {seed}: camera-only {mov_cam:.3f} vs object-aware {mov_obj:.3f}"
        assert pe_cam[movers].mean() > 3.0 * pe_obj[movers].mean(), f"seed {seed}: whole cars"


def test_static_test_labels_parked_static_and_moving_dynamic(pairs, previous_pairs):
    """Cars fully visible in both frames (occlusion 0, >= 50 pixels), sources 4 and 2 (measured: 10 parked
    and 9 moving cars, all labelled right). Movers whose motion moves them by under 1 px between the two
    warps are photometrically indistinguishable from parked cars and are left out: of those 15, 10 came
    out "static" (a limit of the paper's test; see docs/self-supervision.md)."""
    labelled = {"parked": 0, "moving": 0}
    for seed, p in [*pairs.items(), *previous_pairs.items()]:
        res = static_test(p["target"], p["source"], p["depth"], p["K"], p["T"], p["L_t"], p["L_s"], p["valid"],
                          p["slot"])
        cam, obj = _warps(p)
        shift = (cam.uv - obj.uv).norm(dim=1)[0].reshape(H, W)
        occl_t = {o.track_id: o.occlusion for o in p["target_frame"].objects}
        occl_s = {o.track_id: o.occlusion for o in p["source_frame"].objects}
        for n, (i, moving) in enumerate(zip(p["ids"], p["moving"])):
            pixels = p["slot"][0] == n + 1
            if occl_t[i] or occl_s.get(i, 3) or res.pixels[0, n] < 50:
                continue
            if moving and shift[pixels].mean() < 1.0:
                continue
            labelled["moving" if moving else "parked"] += 1
            assert bool(res.static[0, n]) == (not moving), (
                f"seed {seed} car {i} moving={moving}: e_cam {res.error_camera[0, n]:.3f}"
                f" e_obj {res.error_object[0, n]:.3f}")
    assert labelled["parked"] >= 8 and labelled["moving"] >= 8, labelled


def test_scale_loss_zero_for_true_poses_and_grows_with_scaled_translation(pairs):
    for p in pairs.values():
        static = ~torch.tensor([p["moving"]])
        assert static.any() and (~static).any()
        assert scale_loss(p["T"], p["L_t"], p["L_s"], static).item() < 1e-12
        losses = []
        for k in (0.5, 0.8, 1.25, 2.0):
            T = p["T"].clone()
            T[:, :3, 3] *= k
            losses.append(scale_loss(T, p["L_t"], p["L_s"], static).item())
            norm = p["T"][0, :3, 3].abs().sum().item()
            assert losses[-1] == pytest.approx(0.05 * abs(k - 1) * norm, rel=1e-9)
        assert losses[0] > losses[1] > 0 and losses[3] > losses[2] > 0


def test_association_recovers_track_ids_on_a_busy_drive():
    """6 drives x 7 consecutive pairs, ~900 cars with a partner (measured: all matched correctly). Cars
    without a partner (just appeared) stay unmatched unless they are specks of a few pixels far away."""
    correct = total = 0
    for seed in range(6):
        world = SynthWorld(_config(frames=8), seed)
        frames = [world.render(k) for k in range(8)]
        for source, target in zip(frames[:-1], frames[1:]):
            match = associate(target.objects, source.objects)
            source_ids = [o.track_id for o in source.objects]
            for obj, j in zip(target.objects, match):
                if obj.track_id in source_ids:
                    total += 1
                    correct += j >= 0 and source_ids[j] == obj.track_id
                elif j >= 0:
                    assert obj.box2d[3] - obj.box2d[1] < 10, f"car {obj.track_id} matched without a partner"
    assert total > 500 and correct == total, f"{correct} of {total}"
