"""The synthetic world's ground truth is exact: geometry, object motion, instances, boxes, determinism."""

from __future__ import annotations

import dataclasses
import types
from pathlib import Path

import numpy as np
import pytest
import yaml

from objdepth_ros.synth.config import config_to_dict
from objdepth_ros.synth.render import pixel_footprint
from objdepth_ros.synth.scene import EGO_SPEED, ONCOMING, SAME_DIRECTION
from objdepth_ros.synth.texture import (
    Coord,
    Footprint,
    NoiseTextures,
    band,
    disc,
    footprint,
    make_pyramid,
    make_tiles,
    pulses,
)
from objdepth_ros.synth.world import (
    SynthConfig,
    SynthWorld,
    config_from_dict,
    generate_drive,
    load_config,
    synth_intrinsics,
)

ROOT = Path(__file__).resolve().parents[1]
NO_JITTER = {"pitch_deg": 0.0, "roll_deg": 0.0, "yaw_deg": 0.0, "height_m": 0.0}


def tiny(frames=20, width=160, height=48, jitter=True, textures=None, **cars) -> SynthConfig:
    data = {"frames": frames, "camera": {"width": width, "height": height},
            "cars": {"ego_speed_probability": 1.0, **cars}, "textures": textures or {}}
    if not jitter:
        data["ego"] = {"jitter": NO_JITTER}
    return config_from_dict(data)


@pytest.fixture(scope="module")
def drive():
    world = SynthWorld(tiny(), seed=1)
    return world, [world.render(k) for k in range(world.config.frames)]


def backproject(K, u, v, z):
    return (np.linalg.inv(K) @ np.stack([u, v, np.ones_like(u)])) * z


def project(K, X):
    p = K @ X
    return p[0] / p[2], p[1] / p[2]


def test_default_yaml_documents_exactly_the_dataclass_defaults():
    data = yaml.safe_load((ROOT / "config" / "synth_default.yaml").read_text())
    assert data == config_to_dict(SynthConfig())
    assert load_config(ROOT / "config" / "synth_default.yaml") == SynthConfig()


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(ValueError, match="cars.parkd_mean_gap_m"):
        config_from_dict({"cars": {"parkd_mean_gap_m": 3}})
    with pytest.raises(ValueError, match="length_m"):
        config_from_dict({"cars": {"length_m": [5.0, 3.0]}})
    with pytest.raises(ValueError, match="camera.width must be an integer"):
        config_from_dict({"camera": {"width": "wide"}})
    with pytest.raises(ValueError, match="textures.filter_px"):
        config_from_dict({"textures": {"filter_px": -0.5}})
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_config(tmp_path / "missing.yaml")
    partial = tmp_path / "p.yaml"
    partial.write_text("frames: 7\nroad:\n  lanes_per_direction: 1\n")
    config = load_config(partial)
    assert (config.frames, config.road.lanes_per_direction, config.camera.width) == (7, 1, 640)


def test_intrinsics_are_kitti_p_rect_02_scaled_to_the_image():
    K = synth_intrinsics(640, 192)
    sx, sy = 640 / 1242, 192 / 375
    expected = [[721.5377 * sx, 0, 609.5593 * sx], [0, 721.5377 * sy, 172.854 * sy], [0, 0, 1]]
    np.testing.assert_allclose(K, expected, rtol=1e-12)


def test_frames_have_the_documented_fields(drive):
    world, frames = drive
    assert len(frames) == 20
    for k, f in enumerate(frames):
        assert f.stamp_ns == 1_600_000_000_000_000_000 + k * 100_000_000
        assert f.frame_id == "camera" and f.size == (160, 48)
        assert f.image.dtype == np.uint8 and f.image.shape == (48, 160, 3)
        assert f.depth.dtype == np.float32 and f.instances.dtype == np.uint16
        np.testing.assert_allclose(f.K, world.K)
        R = f.T_odom_camera[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(frames[0].T_odom_camera, np.eye(4), atol=1e-12)
    # about 1 m per frame forward (10 m/s at 10 Hz, speed varies by +-10 %)
    steps = [np.linalg.norm(b.T_odom_camera[:3, 3] - a.T_odom_camera[:3, 3]) for a, b in zip(frames, frames[1:])]
    assert min(steps) > 0.85 and max(steps) < 1.15
    # sky (no hit) is NaN and only there; everything else has positive depth within the world's reach
    top = frames[0].depth[0]
    assert np.isnan(top).any()
    hits = np.isfinite(frames[0].depth)
    assert hits.mean() > 0.5 and np.all(frames[0].depth[hits] > world.config.camera.near_m)
    assert np.all(frames[0].depth[hits] < world.config.camera.far_m)


def test_generate_drive_streams_frames(tmp_path):
    gen = generate_drive(tiny(frames=3), seed=5)
    assert isinstance(gen, types.GeneratorType)
    assert [f.stamp_ns for f in gen] == [1_600_000_000_000_000_000 + k * 100_000_000 for k in range(3)]


def test_background_pixels_reproject_exactly_with_the_camera_motion(drive):
    """p_t -> D K^-1 p_t -> T_t->s -> K: casting a ray through that (sub-pixel) position of frame s hits the same
    3D point (depth equal to 1e-9 relative). Its colour: point-sampled textures are exactly brightness constant;
    the default footprint-filtered ones change a little with the footprint (distance), far less than the colour
    half a pixel away (measured: median 0.0014-0.0024, 99 % below 0.033; half a pixel off, median 0.008-0.009)."""
    world, frames = drive
    point_sampled = SynthWorld(tiny(textures={"filter_px": 0.0}), seed=1)
    K = world.K
    rng = np.random.default_rng(0)
    matched = total = 0
    for t, s in [(5, 6), (5, 4), (12, 14)]:
        ft, fs = frames[t], frames[s]
        T = np.linalg.inv(fs.T_odom_camera) @ ft.T_odom_camera  # T_t->s
        bg = np.argwhere((ft.instances == 0) & np.isfinite(ft.depth))
        v, u = bg[rng.choice(len(bg), 1500, replace=False)].T.astype(np.float64)
        at_t = world.cast(t, u, v)
        np.testing.assert_array_equal(at_t["depth"].astype(np.float32), ft.depth[v.astype(int), u.astype(int)])
        # cast is the computation of render: same colours at the pixel centres
        pixel = (v.astype(int), u.astype(int))
        np.testing.assert_array_equal((at_t["rgb"] * 255.0 + 0.5).astype(np.uint8), ft.image[pixel])
        Xs = T[:3, :3] @ backproject(K, u, v, at_t["depth"]) + T[:3, 3:]
        us, vs = project(K, Xs)
        inside = (us > -0.5) & (us < 159.5) & (vs > -0.5) & (vs < 47.5) & (Xs[2] > 0.5)
        at_s = world.cast(s, us[inside], vs[inside])
        z = Xs[2, inside]
        rel = (at_s["depth"] - z) / z
        same = np.abs(rel) < 1e-9
        # the rest is occluded in frame s (a nearer surface on the ray), never farther
        assert np.all(rel[~same] < 0)
        assert same.mean() > 0.97
        # the surface point found at (us, vs) is the same 3D point: sub-pixel correspondence
        found = backproject(K, us[inside], vs[inside], at_s["depth"])
        np.testing.assert_allclose(found[:, same], Xs[:, inside][:, same], rtol=0, atol=1e-8 * z.max())
        colour = np.abs(at_s["rgb"][same] - at_t["rgb"][inside][same]).max(-1)
        assert np.median(colour) < 0.004 and np.percentile(colour, 99) < 0.05
        off = world.cast(s, us[inside][same], vs[inside][same] + 0.5)  # wrong geometry: half a pixel off
        assert np.median(np.abs(off["rgb"] - at_t["rgb"][inside][same]).max(-1)) > 0.006
        exact_t, exact_s = point_sampled.cast(t, u, v), point_sampled.cast(s, us[inside], vs[inside])
        np.testing.assert_array_equal(exact_s["depth"], at_s["depth"])  # filtering leaves the geometry alone
        np.testing.assert_allclose(exact_s["rgb"][same], exact_t["rgb"][inside][same], atol=1e-6)
        matched += same.sum()
        total += len(same)
    assert matched > 3000  # measured: 99.4-99.7 % of in-view points match, all mismatches occluded


def _object_local(E, X):
    return (np.linalg.inv(E) @ np.vstack([X, np.ones(X.shape[1])]))[:3]


@pytest.mark.parametrize("jitter", [True, False])
def test_moving_car_pixels_follow_the_object_pose_not_the_camera_motion(jitter):
    """K L_s L_t^-1 D K^-1 p lands on the same point of the same car in frame s; K T_t->s D K^-1 p does not.

    Measured (seed 2, 320x96, pairs t -> t+1 over 20 frames, 22500 moving-car pixels): the object mapping
    lands within 0.09 px of the exact position with camera jitter (ObjectBox keeps only the yaw of the
    camera-relative rotation; 99 % within 0.076 px) and within 1e-13 px without; the ray there hits the
    same car within 2 cm of the same object point for 99.0 % (jitter) / 99.9 % of the pixels, the rest
    being occluded or disoccluded. The camera-only mapping misses the true position by a median 8.9 px
    (max 49 px) on oncoming cars, 0.38 px on the ego-speed car (which it also puts 1 m too close) and
    0.13 px on same-direction cars, and hits the same object point for only 1.7 % of the pixels (a
    same-direction car whose speed is within a few cm per frame of the ego's).
    """
    world = SynthWorld(tiny(width=320, height=96, jitter=jitter), seed=2)
    K = world.K
    frames = [world.render(k) for k in range(world.config.frames)]
    truths = [world.truth(k) for k in range(world.config.frames)]
    kinds = world.scene.cars.kind
    err_obj, err_cam, kind_of, same_obj, same_cam = [], [], [], [], []
    for t in range(len(frames) - 1):
        s = t + 1
        ft, fs = frames[t], frames[s]
        T = np.linalg.inv(fs.T_odom_camera) @ ft.T_odom_camera
        in_s = {o.track_id: o for o in fs.objects}
        cars = [o for o in ft.objects if o.moving and o.track_id in in_s]
        exact = {}
        for tr, key in ((truths[t], "t"), (truths[s], "s")):
            for tid, E in zip(tr.track_ids, tr.T_camera_objects):
                exact[key, int(tid)] = E
        if not jitter:
            for o in cars:
                np.testing.assert_allclose(o.pose(), exact["t", o.track_id], atol=1e-9)
        # every moving-car pixel of frame t, with its car's object motion (ObjectBox) and exact poses
        track = ft.instances.copy()
        track[~np.isin(track, [o.track_id for o in cars])] = 0
        v, u = np.nonzero(track)
        track = track[v, u].astype(int)
        u, v = u.astype(np.float64), v.astype(np.float64)
        per_pixel = {name: np.stack([m[tid] for tid in track]) for name, m in (
            ("object", {o.track_id: in_s[o.track_id].pose() @ np.linalg.inv(o.pose()) for o in cars}),
            ("E_t", {o.track_id: exact["t", o.track_id] for o in cars}),
            ("E_s", {o.track_id: exact["s", o.track_id] for o in cars}))}
        X = np.vstack([backproject(K, u, v, world.cast(t, u, v)["depth"]), np.ones_like(u)])
        local_t = np.einsum("nij,jn->in", np.linalg.inv(per_pixel["E_t"]), X)[:3]
        motion_true = per_pixel["E_s"] @ np.linalg.inv(per_pixel["E_t"])
        true = project(K, np.einsum("nij,jn->in", motion_true, X)[:3])
        for motion, errs, same in ((per_pixel["object"], err_obj, same_obj), (T, err_cam, same_cam)):
            Y = np.einsum("nij,jn->in", motion, X) if motion.ndim == 3 else motion @ X
            p = project(K, Y[:3])
            errs.append(np.hypot(p[0] - true[0], p[1] - true[1]))
            hit = world.cast(s, *p)
            found = np.vstack([backproject(K, p[0], p[1], hit["depth"]), np.ones_like(u)])
            local_s = np.einsum("nij,jn->in", np.linalg.inv(per_pixel["E_s"]), found)[:3]
            same.append((hit["instance"] == track) & (np.linalg.norm(local_s - local_t, axis=0) < 0.02))
        kind_of.append(kinds[track - 1])
    err_obj, err_cam, kind_of = np.concatenate(err_obj), np.concatenate(err_cam), np.concatenate(kind_of)
    same_obj, same_cam = np.concatenate(same_obj), np.concatenate(same_cam)
    assert len(err_obj) > 3000 and {ONCOMING, SAME_DIRECTION, EGO_SPEED} <= set(kind_of)
    assert err_obj.max() < (0.15 if jitter else 1e-9)
    assert same_obj.mean() > 0.98
    assert same_cam.mean() < 0.05
    assert np.median(err_cam[kind_of == ONCOMING]) > 4.0
    assert np.median(err_cam[kind_of == EGO_SPEED]) > 0.2


def test_instances_agree_with_the_listed_boxes(drive):
    world, frames = drive
    cfg = world.config.cars
    for k, f in enumerate(frames):
        truth = world.truth(k)
        ids = {o.track_id for o in f.objects}
        assert len(ids) == len(f.objects)
        assert set(np.unique(f.instances)) - {0} == ids
        for o in f.objects:
            v, u = np.nonzero(f.instances == o.track_id)
            left, top, right, bottom = o.box2d
            assert left <= u.min() and u.max() <= right and top <= v.min() and v.max() <= bottom
            assert 0 <= left <= right <= 159 and 0 <= top <= bottom <= 47
            assert 0.0 <= o.truncation <= 1.0 and o.occlusion in (0, 1, 2)
            assert o.class_name == "Car" and isinstance(o.moving, bool)
            lo = np.array([cfg.length_m[0], cfg.height_m[0], cfg.width_m[0]])
            hi = np.array([cfg.length_m[1], cfg.height_m[1], cfg.width_m[1]])
            assert np.all(lo <= o.size) and np.all(o.size <= hi)
            # the car pixels lie on the surface of the listed cuboid (float32 depth: 1e-5 relative)
            E = truth.T_camera_objects[list(truth.track_ids).index(o.track_id)]
            np.testing.assert_allclose(o.center, E[:3, 3], atol=1e-9)
            # ObjectBox keeps the camera-relative yaw; the camera's pitch/roll jitter is below 0.5 degrees
            cos_angle = (np.trace(o.pose()[:3, :3].T @ E[:3, :3]) - 1) / 2
            assert cos_angle > np.cos(np.deg2rad(0.5))
            X = backproject(world.K, u.astype(float), v.astype(float), f.depth[v, u].astype(np.float64))
            local = _object_local(E, X)
            on_surface = np.max(np.abs(local) / (o.size[:, None] / 2), axis=0)
            np.testing.assert_allclose(on_surface, 1.0, atol=2e-4 * max(1.0, np.abs(X[2]).max() / 10))
    kinds = {world.scene.cars.kind[o.track_id - 1] for f in frames for o in f.objects}
    assert {0, ONCOMING, SAME_DIRECTION, EGO_SPEED} <= kinds  # parked, oncoming, same direction, ego speed


def test_ego_speed_car_keeps_its_distance_and_parked_cars_stay_put(drive):
    world, frames = drive
    ego_id = int(world.scene.cars.track_id[world.scene.cars.kind == EGO_SPEED][0])
    truths = [world.truth(k) for k in range(len(frames))]
    gaps = []
    for tr in truths:
        i = list(tr.track_ids).index(ego_id)
        gaps.append(tr.T_world_objects[i, 2, 3] - tr.T_world_camera[2, 3])
    np.testing.assert_allclose(gaps, gaps[0], atol=1e-9)  # same z-distance ahead in every frame
    parked = {}
    for tr in truths:
        for tid, T, moving in zip(tr.track_ids, tr.T_world_objects, tr.moving):
            if not moving:
                np.testing.assert_array_equal(parked.setdefault(int(tid), T), T)


def test_occlusion_levels_follow_the_hidden_fraction_of_each_car():
    """Occlusion = 1 - visible pixels / pixels the car covers when rendered alone, thresholds 0.1 and 0.5."""
    from objdepth_ros.synth.render import cast, grid_regions, project_boxes

    world = SynthWorld(tiny(frames=1, width=320, height=96), seed=1)
    f = world.render(0)
    T_wc, boxes, n_static, car_idx = world._geometry(0)
    d = world._dirs(T_wc[:3, :3], world._u[None, :], world._v[:, None])  # the pixel grid's world rays
    track_of = {int(world.scene.cars.track_id[i]): n_static + j for j, i in enumerate(car_idx)}
    levels = []
    for o in f.objects:
        alone = boxes.take([track_of[o.track_id]])
        extent = project_boxes(alone, np.linalg.inv(T_wc), world.K, world.config.camera.near_m)
        _, hit, _ = cast(T_wc[:3, 3], d, alone, grid_regions(extent, 320, 96), world.config.camera.near_m,
                         world.config.camera.far_m, extent[:, 4], np.ones(1, bool))
        hidden = 1 - np.count_nonzero(f.instances == o.track_id) / np.count_nonzero(hit == 0)
        assert 0 <= hidden < 1
        assert o.occlusion == (0 if hidden < 0.1 else 1 if hidden < 0.5 else 2)
        levels.append(o.occlusion)
    assert set(levels) == {0, 1, 2}


def test_textures_have_gradient_everywhere_but_the_sky():
    """No flat patch (all four neighbours equal in uint8 RGB) bigger than a few pixels outside the sky."""
    import cv2

    world = SynthWorld(tiny(frames=1, width=640, height=192), seed=3)
    f = world.render(0)
    img = f.image.astype(np.int16)
    flat = np.ones(img.shape[:2], bool)
    for dv, du in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        flat &= np.all(img == np.roll(img, (dv, du), axis=(0, 1)), axis=2)
    flat &= np.isfinite(f.depth)
    flat[[0, -1]] = flat[:, [0, -1]] = False
    n, labels, stats, _ = cv2.connectedComponentsWithStats(flat.astype(np.uint8), connectivity=4)
    largest = stats[1:, cv2.CC_STAT_AREA].max() if n > 1 else 0
    assert largest <= 6


def test_texture_filtering_changes_colours_only():
    """Point-sampled, footprint-filtered and anisotropic textures: same depth, instances, boxes and poses, bit
    for bit; only the image differs."""
    worlds = [SynthWorld(tiny(frames=3, textures=tx), seed=1)
              for tx in ({"filter_px": 0.0}, {}, {"max_taps": 8})]
    for k in range(3):
        frames = [w.render(k) for w in worlds]
        for f in frames[1:]:
            for name in ("depth", "instances", "T_odom_camera", "K"):
                assert getattr(f, name).tobytes() == getattr(frames[0], name).tobytes()
            assert len(f.objects) == len(frames[0].objects)
            for oa, ob in zip(f.objects, frames[0].objects):
                for field in dataclasses.fields(oa):
                    np.testing.assert_array_equal(getattr(oa, field.name), getattr(ob, field.name))
            assert f.image.tobytes() != frames[0].image.tobytes()


def test_filtered_textures_match_a_supersampled_reference():
    """Against the Gaussian-weighted (std 0.5 px) average of 144 point samples over +-1.5 px around 800 random
    pixel centres whose samples all hit the same surface: RMSE 0.064 point-sampled, 0.016 filtered by the
    footprint's long axis (default), 0.014 anisotropic (measured, seed 0, 160x48)."""
    config = tiny(frames=4, textures={"filter_px": 0.0})
    point = SynthWorld(config, seed=0)
    frame = point.render(3)
    rng = np.random.default_rng(0)
    hits = np.argwhere(np.isfinite(frame.depth))
    v, u = hits[rng.choice(len(hits), 800, replace=False)].T.astype(np.float64)
    grid = (np.arange(12) + 0.5) / 12 * 3 - 1.5
    du, dv = (a.ravel() for a in np.meshgrid(grid, grid))
    weight = np.exp(-(du**2 + dv**2) / (2 * 0.5**2))
    samples = point.cast(3, u[:, None] + du, v[:, None] + dv)
    one_surface = (samples["hit"] == point.cast(3, u, v)["hit"][:, None]).all(1)
    reference = np.einsum("s,nsc->nc", weight / weight.sum(), samples["rgb"])[one_surface]
    rmse = {}
    for name, tx in (("point", {"filter_px": 0.0}), ("filtered", {}), ("anisotropic", {"max_taps": 8})):
        rgb = SynthWorld(tiny(frames=4, textures=tx), seed=0).cast(3, u, v)["rgb"][one_surface]
        rmse[name] = np.sqrt(np.mean((rgb - reference) ** 2))
    assert one_surface.sum() > 400
    assert rmse["filtered"] < 0.4 * rmse["point"], rmse
    assert rmse["anisotropic"] < 0.95 * rmse["filtered"], rmse


def test_pyramid_levels_blur_a_cosine_by_their_gaussian():
    """Level j of the pyramid is the tile blurred to a std of 0.5 * 2^j texels: a cosine of frequency f keeps its
    phase and is scaled by exp(-2 pi^2 (s_j^2 - 0.5^2) f^2)."""
    n = 64
    i = np.arange(n)
    phase = 2 * np.pi * (3 * i[None, :] + 5 * i[:, None]) / n
    tile = (0.5 + 0.2 * np.cos(phase)).astype(np.float32)
    pyramid = make_pyramid(np.stack([tile, tile]))
    assert pyramid.shape == (2, 7, n, n)
    f2 = (3**2 + 5**2) / n**2
    for j in range(7):
        gain = np.exp(-2 * np.pi**2 * ((0.5 * 2**j) ** 2 - 0.25) * f2)
        np.testing.assert_allclose(pyramid[1, j], 0.5 + 0.2 * gain * np.cos(phase), atol=2e-6)


def test_box_filtered_patterns_equal_brute_force_averages():
    """band / pulses / disc with a footprint = the mean of the point-sampled pattern over the box of that width;
    without derivatives they are the point-sampled indicators."""
    rng = np.random.default_rng(3)
    x = rng.uniform(-2, 2, 300)
    w = rng.uniform(0.01, 3.0, 300)
    c = Coord(x, w / np.sqrt(12), np.zeros_like(w))  # width() = sqrt(12) * 1 px * |derivative| = w
    box = x[:, None] + w[:, None] * (np.arange(4000)[None, :] + 0.5) / 4000 - w[:, None] / 2
    np.testing.assert_allclose(band(c, -0.4, 0.7, 1.0), np.mean((box > -0.4) & (box < 0.7), 1), atol=1e-3)
    frac = box - np.floor(box)
    np.testing.assert_allclose(pulses(c, 0.3, 0.8, 1.0), np.mean((frac >= 0.3) & (frac < 0.8), 1), atol=1e-3)
    near_edge = w < 1  # seen along a radius, the disc's edge is a step at the radius
    dist, box_dist = 1.8 + 0.5 * x[near_edge], 1.8 + 0.5 * box[near_edge]
    np.testing.assert_allclose(disc(dist**2, 0.5 * w[near_edge], 1.8), np.mean(box_dist < 1.8, 1), atol=1e-3)
    point = Coord(x)
    np.testing.assert_array_equal(band(point, -0.4, 0.7, 1.0), (x > -0.4) & (x < 0.7))
    np.testing.assert_array_equal(pulses(point, 0.3, 0.8, 1.0), ((x - np.floor(x)) >= 0.3) & ((x - np.floor(x)) < 0.8))
    np.testing.assert_array_equal(disc(x**2, None, 1.0), np.abs(x) < 1.0)


def test_footprint_on_the_road_ahead_and_on_a_wall():
    """Ray differentials, camera level at height h: the road point at depth z below the image centre has a
    footprint of std sigma z / fx across and sigma z^2 / (fy h) along the road; a wall facing the camera at
    depth z, sigma z / fx and sigma z / fy."""
    fx, fy, h, sigma = 372.0, 369.0, 1.65, 0.5
    step = (np.array([1 / fx, 0.0, 0.0]), np.array([0.0, 1 / fy, 0.0]))
    z = np.array([5.0, 20.0, 60.0])
    d = np.stack([np.zeros(3), h / z, np.ones(3)])  # rays to the ground y = h ahead (camera frame, y down)
    du, dv = pixel_footprint(z, d, np.array([0.0, 1.0, 0.0]), step)
    X = z * d
    fp = footprint(Coord(X[0], du[0], dv[0]), Coord(X[2], du[2], dv[2]), sigma)
    np.testing.assert_allclose(fp.minor, sigma * z / fx, rtol=1e-5)  # float32
    np.testing.assert_allclose(fp.major, sigma * z**2 / (fy * h), rtol=1e-5)
    np.testing.assert_allclose(np.abs(fp.eb), 1.0, atol=1e-6)  # the long axis runs along the road
    wall = np.stack([np.array([-0.3, 0.0, 0.4]), np.array([0.1, -0.2, 0.3]), np.ones(3)])
    du, dv = pixel_footprint(z, wall, np.array([0.0, 0.0, 1.0]), step)
    fp = footprint(Coord(z * wall[0], du[0], dv[0]), Coord(z * wall[1], du[1], dv[1]), sigma)
    np.testing.assert_allclose(fp.major, sigma * z / fy, rtol=1e-5)
    np.testing.assert_allclose(fp.minor, sigma * z / fx, rtol=1e-5)
    assert footprint(Coord(X[0]), Coord(X[2]), sigma) is None  # point sampling


def test_noise_lookups_from_point_sample_to_tile_mean():
    """A footprint below a texel reads the tile like a point sample; a footprint of many tiles reads its mean."""
    tex = NoiseTextures(5, 64, filtered=True)
    point = NoiseTextures(5, 64, filtered=False)
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-50, 50, 500), rng.uniform(-50, 50, 500)
    tiny_fp = Footprint(np.full(500, 1e-4, np.float32))
    for got, want in zip(tex.sample(a, b, (0.035, 0.33), tiny_fp, 1), point.sample(a, b, (0.035, 0.33), None, 1)):
        np.testing.assert_allclose(got, want, atol=1e-5)  # grid_sample reads a float32 grid
    huge = Footprint(np.full(500, 1e3, np.float32), np.full(500, 1e3, np.float32), np.ones(500, np.float32),
                     np.zeros(500, np.float32))
    tiles = make_tiles(5, 64)
    for taps in (1, 8):
        for got, tile in zip(tex.sample(a, b, (0.035, 0.33), huge, taps), tiles):
            np.testing.assert_allclose(got, tile.mean(), atol=2e-3)  # top level: std 6e-4 (0.7 % of the lowest mode)


def test_same_seed_same_bytes_different_seed_differs():
    a = list(generate_drive(tiny(frames=3), seed=11))
    b = list(generate_drive(tiny(frames=3), seed=11))
    c = list(generate_drive(tiny(frames=3), seed=12))
    for fa, fb in zip(a, b):
        for name in ("image", "depth", "instances", "T_odom_camera", "K"):
            assert getattr(fa, name).tobytes() == getattr(fb, name).tobytes()
        assert len(fa.objects) == len(fb.objects)
        for oa, ob in zip(fa.objects, fb.objects):
            for field in dataclasses.fields(oa):
                np.testing.assert_array_equal(getattr(oa, field.name), getattr(ob, field.name))
    assert a[0].image.tobytes() != c[0].image.tobytes()
    assert a[1].depth.tobytes() != c[1].depth.tobytes()


def test_synth_command_writes_a_bag_that_reads_back(tmp_path, capsys):
    from objdepth_ros.bag.readers import read_frames
    from objdepth_ros.cli import main

    out = tmp_path / "drive"
    assert main(["synth", "--out", str(out), "--frames", "3", "--size", "96x32", "--seed", "4"]) == 0
    assert "3 frames, 96x32, seed 4" in capsys.readouterr().out
    config = load_config()
    config.frames, config.camera.width, config.camera.height = 3, 96, 32
    for expected, got in zip(generate_drive(config, 4), read_frames(out), strict=True):
        assert got.stamp_ns == expected.stamp_ns and got.frame_id == "camera"
        np.testing.assert_array_equal(got.image, expected.image)
        np.testing.assert_array_equal(got.depth, expected.depth)
        np.testing.assert_array_equal(got.instances, expected.instances)
        np.testing.assert_allclose(got.T_odom_camera, expected.T_odom_camera, atol=1e-9)
        assert [o.track_id for o in got.objects] == [o.track_id for o in expected.objects]
    assert main(["synth", "--out", str(out), "--frames", "2", "--size", "96x32"]) == 1
    assert "--force" in capsys.readouterr().err
    assert main(["synth", "--out", str(out), "--frames", "2", "--size", "96x32", "--force"]) == 0
    assert main(["synth", "--out", str(tmp_path / "x"), "--config", str(tmp_path / "nope.yaml")]) == 2
    with pytest.raises(SystemExit):
        main(["synth", "--size", "640by192"])


def test_worker_processes_write_the_same_bag_bytes(tmp_path, capsys):
    """2 render processes give the in-process renderer's bag byte for byte. rosbags writes no clock time into
    the MCAP file or metadata.yaml, but the bag's name is in both: the two bags are named alike."""
    from objdepth_ros.cli import main

    bags = {}
    for workers in (1, 2):
        out = tmp_path / f"workers{workers}" / "drive"
        assert main(["synth", "--out", str(out), "--frames", "4", "--size", "128x40", "--seed", "3",
                     "--workers", str(workers)]) == 0
        assert f"{workers} worker" in capsys.readouterr().out
        bags[workers] = {f.relative_to(out).as_posix(): f.read_bytes() for f in sorted(out.rglob("*")) if f.is_file()}
    assert sorted(bags[1]) == ["drive.mcap", "metadata.yaml"]
    assert bags[1] == bags[2]
    with pytest.raises(SystemExit):
        main(["synth", "--workers", "-1"])


def test_closing_a_parallel_drive_early_stops_its_workers():
    import multiprocessing

    frames = generate_drive(tiny(frames=8), seed=5, workers=2)
    first = next(frames)
    assert len(multiprocessing.active_children()) == 2
    frames.close()
    assert multiprocessing.active_children() == []
    assert first.image.tobytes() == SynthWorld(tiny(frames=8), seed=5).render(0).image.tobytes()
