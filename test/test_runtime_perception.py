"""runtime.Perception: tracking, motion labels, scale correction and odometry against synthetic ground truth.

The pipeline logic is checked with oracle networks (exact depth, poses and boxes of a synthetic drive, with
PoseNet's translation deliberately at half scale), so every expected value is exact. The real networks
(lite config, random weights) are checked for shapes, units and the bad-input paths.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import torch

from objdepth_ros.evaluation.odometry import evaluate_odometry
from objdepth_ros.geometry.camera import scale_intrinsics
from objdepth_ros.model.checkpoint import save_checkpoint
from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.runtime.perception import (
    Perception,
    PerceptionConfig,
    image_to_tensor,
    shrink,
    translation_consistency,
)
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive
from objdepth_ros.viz.colormaps import colorize_depth

# the lite networks at a smaller input size still, so the suite stays fast on a shared 2-core machine
LITE = dataclasses.replace(ModelConfig.from_yaml("config/model_lite.yaml"), input_size=(160, 64)).validate()


@pytest.fixture(autouse=True)
def one_thread():
    """The pipeline on one thread, whatever an earlier test left: with more, `parallel_networks: auto` times the
    networks at construction, before an oracle has a frame to answer with."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def drive():
    cfg = config_from_dict({"frames": 16, "camera": {"width": 320, "height": 96}})
    return list(generate_drive(cfg, 3))


@pytest.fixture(scope="module")
def models(drive):
    torch.manual_seed(0)
    m = build_models(LITE)
    m.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in drive])
    return m


def visible(objects):
    return [o for o in objects if 2.0 < o.center[2] < 60.0]


class Oracle(Perception):
    """Perception with the networks replaced by the drive's ground truth; PoseNet translation scaled."""

    pose_scale = 0.5

    def feed(self, frame):
        self.prev, self.cur = getattr(self, "cur", None), frame
        return self.process(frame.stamp_ns, frame.image, frame.K, frame.frame_id)

    def _depth(self, x):
        return cv2.resize(np.nan_to_num(self.cur.depth, nan=80.0), self.input_size, interpolation=cv2.INTER_NEAREST)

    def _pose(self, previous, current):
        T = np.linalg.inv(self.prev.T_odom_camera) @ self.cur.T_odom_camera
        T[:3, 3] *= self.pose_scale
        return T

    def _objects(self, image, K, image_size):
        return [dataclasses.replace(o, track_id=-1, moving=None) for o in visible(self.cur.objects)]


@pytest.mark.parametrize("consistent", [False, True])
def test_oracle_scale_correction_recovers_metric_odometry_and_labels_movers(models, drive, consistent):
    """Exact depth, PoseNet's translation at half scale: the parked cars' motion corrects the translation
    (scale 2); with the translation first fitted to the depth (factor 2), the depth needs no correction (1)."""
    p = Oracle(models, PerceptionConfig(scale_source="motion", consistent_translation=consistent))
    assert sum(o.moving for o in visible(drive[0].objects)) >= 2  # the drive has moving and parked cars
    assert sum(not o.moving for o in visible(drive[0].objects)) >= 2
    track_map: dict[int, int] = {}
    for k, frame in enumerate(drive):
        r = p.feed(frame)
        pred = r.prediction
        assert pred.stamp_ns == frame.stamp_ns and pred.frame_id == frame.frame_id
        T_gt = np.linalg.inv(drive[0].T_odom_camera) @ frame.T_odom_camera
        if k == 0:
            assert r.T_t_to_s is None and np.array_equal(pred.T_odom_camera, np.eye(4))
            continue
        # half-scale PoseNet translation corrected from the parked cars (or the depth), from the first motion on
        assert r.scale == pytest.approx(1.0 if consistent else 2.0, rel=0.02)
        assert r.translation_factor == (pytest.approx(2.0, rel=0.02) if consistent else 1.0)
        np.testing.assert_allclose(pred.T_odom_camera[:3, 3], T_gt[:3, 3], atol=0.02 * k)
        gt = {o.track_id: o for o in visible(frame.objects)}
        prev_ids = {o.track_id for o in visible(drive[k - 1].objects)}
        for obj, truth in zip(pred.objects, visible(frame.objects)):
            if truth.track_id in prev_ids:  # seen before: keeps its track, labelled as the truth says
                assert track_map.setdefault(truth.track_id, obj.track_id) == obj.track_id
                assert obj.moving == gt[truth.track_id].moving, (k, truth.track_id, r.speeds.get(obj.track_id))
            else:
                assert obj.moving is None and obj.track_id not in track_map.values()
                track_map[truth.track_id] = obj.track_id
    assert len(set(track_map.values())) == len(track_map)  # one predicted track per true track
    np.testing.assert_allclose(r.twist[2], np.linalg.norm(r.T_t_to_s[:3, 3]) / 0.1, rtol=0.05)


class ShrunkOracle(Oracle):
    """The oracle whose DepthNet and PoseNet share one wrong scale, as a scale-free pair does."""

    pose_scale = 0.6

    def _depth(self, x):
        return super()._depth(x) * np.float32(self.pose_scale)


def test_scale_from_box_depth_is_right_from_the_first_frame_and_makes_depth_and_odometry_metric(models, drive):
    p = ShrunkOracle(models, PerceptionConfig(scale_source="depth"))
    for k, frame in enumerate(drive):
        r = p.feed(frame)
        # the boxes' depth over DepthNet's on their pixels: 1 / 0.6, also on the first frame (no motion needed)
        assert r.scale == pytest.approx(1 / 0.6, rel=0.01), k
        truth = cv2.resize(np.nan_to_num(frame.depth, nan=80.0), p.input_size, interpolation=cv2.INTER_NEAREST)
        np.testing.assert_allclose(r.prediction.depth, truth, rtol=0.01)
        T_gt = np.linalg.inv(drive[0].T_odom_camera) @ frame.T_odom_camera
        np.testing.assert_allclose(r.prediction.T_odom_camera[:3, 3], T_gt[:3, 3], atol=0.02 * max(k, 1))
    assert p.counters["scale_updates"] == len(drive)
    p = ShrunkOracle(models, PerceptionConfig(scale_source="depth", scale_correction=False))
    assert p.feed(drive[0]).scale == 1.0 and p.counters["scale_updates"] == 0
    with pytest.raises(ValueError, match="perception.scale_source"):
        PerceptionConfig(scale_source="lidar").validate()


class InconsistentOracle(ShrunkOracle):
    """The scale-free pair of ShrunkOracle, with PoseNet's translation 15 % short of its own DepthNet's scale:
    what the demo's trained pair did on its held-out drives (odometry scale 0.83 against depth 1.02)."""

    pose_scale = 0.6 * 0.85

    def _depth(self, x):
        return Oracle._depth(self, x) * np.float32(0.6)


def _odometry_and_depth_scale(p, drive):
    """(published odometry scale: predicted / true distance, published depth scale: median of the per-frame
    median of predicted / true depth) over a drive, as `objdepth eval odom` and `eval depth` report them."""
    poses, ratios = [], []
    for frame in drive:
        r = p.feed(frame)
        poses.append(r.prediction.T_odom_camera)
        truth = cv2.resize(np.nan_to_num(frame.depth, nan=80.0), p.input_size, interpolation=cv2.INTER_NEAREST)
        ratios.append(np.median(r.prediction.depth / truth))
    odom = evaluate_odometry([(np.stack([f.T_odom_camera for f in drive]), np.stack(poses))])
    return odom["scale_ratio"], float(np.median(ratios))


@pytest.mark.parametrize("source", ["ground", "depth"])
def test_published_odometry_and_depth_share_one_scale_on_a_drive_with_known_motion(models, drive, source):
    """Depth and odometry both within 5 % of metric and of each other, though PoseNet's translation disagrees
    with DepthNet's depth by 15 %: the translation is fitted to the depth, then the one scale applies, from
    the road (the default) or from the boxes."""
    p = InconsistentOracle(models, PerceptionConfig(scale_source=source))
    odom, depth = _odometry_and_depth_scale(p, drive)
    assert abs(depth - 1) <= 0.05 and abs(odom - 1) <= 0.05, (odom, depth)
    assert abs(odom / depth - 1) <= 0.05, (odom, depth)
    assert p.translation_factor == pytest.approx(1 / 0.85, rel=0.03)
    assert p.counters["translation_updates"] == len(drive) - 1
    # the same drive without the fit: one factor on both leaves the odometry 15 % short, and the check sees it
    p = InconsistentOracle(models, PerceptionConfig(scale_source=source, consistent_translation=False))
    odom, depth = _odometry_and_depth_scale(p, drive)
    assert abs(depth - 1) <= 0.05 and odom / depth == pytest.approx(0.85, rel=0.01)


class FarMoversOracle(Oracle):
    """Exact depth and PoseNet, except that the moving cars' pixels are predicted 1.6x too far: what the demo's
    DepthNet did with the co-moving cars of its held-out drive test_s101 (docs/node.md "One scale")."""

    pose_scale = 1.0

    def _depth(self, x):
        depth = super()._depth(x)
        sx, sy = self.input_size[0] / self.cur.size[0], self.input_size[1] / self.cur.size[1]
        far = depth.copy()
        for o in visible(self.cur.objects):
            if o.moving:
                x0, y0, x1, y1 = o.box2d
                box = (slice(int(y0 * sy), int(np.ceil(y1 * sy))), slice(int(x0 * sx), int(np.ceil(x1 * sx))))
                far[box] = depth[box] * np.float32(1.6)
        return far


def test_the_depth_scale_comes_from_the_static_objects_so_co_moving_cars_predicted_too_far_do_not_pull_it(
        models, drive):
    """With every box (moving cars too), the too-far movers pull the scale, and with it the static scene and the
    odometry, short of metric; with the boxes of the objects tracked as static it stays metric, and depth and
    odometry agree within 5 %."""
    p = FarMoversOracle(models, PerceptionConfig(scale_source="depth", scale_objects="all"))
    odom_all, _ = _odometry_and_depth_scale(p, drive)
    scale_all = p.scale
    p = FarMoversOracle(models, PerceptionConfig(scale_source="depth"))  # scale_objects: static, the default
    odom, depth = _odometry_and_depth_scale(p, drive)
    assert abs(p.scale - 1) <= 0.02 and abs(odom - 1) <= 0.05 and abs(depth - 1) <= 0.05, (p.scale, odom, depth)
    assert scale_all < 0.95 and odom_all < 0.95, (scale_all, odom_all)  # 0.89 and 0.86 here
    with pytest.raises(ValueError, match="perception.scale_objects"):
        PerceptionConfig(scale_objects="moving").validate()


def test_translation_consistency_finds_the_factor_that_synthesises_the_frame(drive):
    prev, cur = drive[4], drive[5]
    size = (160, 64)
    K = scale_intrinsics(cur.K, size[0] / cur.size[0], size[1] / cur.size[1])
    depth = cv2.resize(np.nan_to_num(cur.depth, nan=80.0), size, interpolation=cv2.INTER_NEAREST)
    T = np.linalg.inv(prev.T_odom_camera) @ cur.T_odom_camera
    T[:3, 3] *= 0.7  # PoseNet 30 % short
    x_t, x_s = (image_to_tensor(f.image, size, torch.device("cpu")) for f in (cur, prev))
    mask = np.ones(depth.shape, bool)
    for o in cur.objects:  # the cars, some of them moving, are left out as the runtime leaves them out
        x0, y0, x1, y1 = (np.asarray(o.box2d) * (size[0] / cur.size[0])).astype(int)
        mask[max(y0, 0):max(y1 + 1, 0), max(x0, 0):max(x1 + 1, 0)] = False
    assert translation_consistency(x_t, x_s, depth, K, T, mask) == pytest.approx(1 / 0.7, rel=0.02)
    # the search is centred on the filtered factor and reaches max_step either side
    assert translation_consistency(x_t, x_s, depth, K, T, mask, around=1.2, max_step=1.5) == \
        pytest.approx(1 / 0.7, rel=0.02)
    assert translation_consistency(x_t, x_s, depth, K, T, np.zeros_like(mask)) is None


def test_translation_consistency_on_block_means_finds_the_same_factor_at_a_quarter_of_the_pixels():
    """perception.fit_pixels: the paper's 640x192 depth is searched on 2x2 block means (320x96)."""
    frames = list(generate_drive(config_from_dict({"frames": 6, "camera": {"width": 640, "height": 192}}), 3))
    prev, cur = frames[3], frames[4]
    depth = np.nan_to_num(cur.depth, nan=80.0)
    T = np.linalg.inv(prev.T_odom_camera) @ cur.T_odom_camera
    T[:3, 3] *= 0.7  # PoseNet 30 % short
    x_t, x_s = (image_to_tensor(f.image, (640, 192), torch.device("cpu")) for f in (cur, prev))
    mask = np.ones(depth.shape, bool)
    for o in cur.objects:
        x0, y0, x1, y1 = np.asarray(o.box2d).astype(int)
        mask[max(y0, 0):max(y1 + 1, 0), max(x0, 0):max(x1 + 1, 0)] = False
    full = translation_consistency(x_t, x_s, depth, cur.K, T, mask)
    blocks = translation_consistency(x_t, x_s, depth, cur.K, T, mask,
                                     max_pixels=PerceptionConfig().fit_pixels)
    assert full == pytest.approx(1 / 0.7, rel=0.01) and blocks == pytest.approx(1 / 0.7, rel=0.01)
    assert blocks == pytest.approx(full, rel=0.005)  # 0.5-0.6 % against 0.3-0.4 % off on six pairs here
    assert translation_consistency(x_t, x_s, depth, cur.K, T, np.zeros_like(mask), max_pixels=32768) is None
    with pytest.raises(ValueError, match="fit_pixels"):
        PerceptionConfig(fit_pixels=50).validate()


def test_the_scale_from_the_boxes_on_every_other_pixel_is_the_scale_from_every_pixel(models, drive):
    """perception.fit_pixels: the boxes' depth against a depth map 0.8x too near, on every pixel and on every
    other pixel of every other row, gives the same scale, 1 / 0.8."""
    cur = drive[5]
    depth = (np.nan_to_num(cur.depth, nan=80.0) * 0.8).astype(np.float32)  # (96, 320): 30720 pixels
    w_in, h_in = models.config.input_size
    K_net = scale_intrinsics(cur.K, w_in / cur.size[0], h_in / cur.size[1])
    scales = []
    for fit_pixels in (0, 8000):  # every pixel; every other one (160x48)
        p = Perception(models, PerceptionConfig(scale_source="depth", fit_pixels=fit_pixels))
        p._scale_from_depth(depth, K_net, cur.objects, np.ones(len(cur.objects), bool))
        assert p.counters["scale_updates"] == 1
        scales.append(p.scale)
    assert scales[0] == pytest.approx(1 / 0.8, rel=0.01) and scales[1] == pytest.approx(scales[0], rel=0.01)


def test_boxes_cut_by_the_image_border_and_placed_too_far_do_not_pull_the_scale(models, drive):
    """perception.scale_in_view: on a frame with two boxes the border cuts, both placed 1.5x too far (ObjectNet
    put cut boxes 6.6 % too far, the nearest 47 %: docs/training.md), and one box in view, all exact otherwise,
    the scale from every box is the cut boxes' (their median), the scale from the boxes in view is metric."""
    cur = drive[15]  # two cars cut at the image's left and right edges, each on hundreds of pixels
    depth = np.nan_to_num(cur.depth, nan=80.0).astype(np.float32)  # exact depth at the frame's own size
    w_in, h_in = models.config.input_size
    K_net = scale_intrinsics(cur.K, w_in / cur.size[0], h_in / cur.size[1])
    cut = [o for o in visible(cur.objects) if o.truncation > 0]
    inside = [o for o in visible(cur.objects) if o.truncation == 0 and o.center[2] < 20]
    assert len(cut) == 2 and inside, "the drive changed: pick a frame with two cut boxes"
    # 1.5x as far and 1.5x as large: the same silhouette on the same pixels, each ray entering 1.5x as deep
    objects = [dataclasses.replace(o, center=o.center * 1.5, size=o.size * 1.5) for o in cut] + inside[:1]
    scales = {}
    for in_view in (False, True):
        p = Perception(models, PerceptionConfig(scale_source="depth", scale_in_view=in_view))
        p._scale_from_depth(depth, K_net, objects, np.ones(len(objects), bool))
        assert p.counters["scale_updates"] == 1
        scales[in_view] = p.scale
    assert scales[False] == pytest.approx(1.5, rel=0.02) and scales[True] == pytest.approx(1.0, rel=0.02), scales


def test_time_backwards_resets_and_a_gap_keeps_odometry(models, drive):
    p = Oracle(models, PerceptionConfig(max_gap_s=0.5, scale_source="motion"))
    for frame in drive[:5]:
        r = p.feed(frame)
    far = r.prediction.T_odom_camera.copy()
    assert far[2, 3] > 3.0
    r = p.feed(drive[1])  # time goes backwards
    assert "backwards" in r.reset and p.counters["resets_time"] == 1
    assert np.array_equal(r.prediction.T_odom_camera, np.eye(4)) and r.T_t_to_s is None
    assert all(o.moving is None for o in r.prediction.objects)
    r = p.feed(drive[10])  # 0.9 s later: a gap
    assert "max_gap_s" in r.reset and p.counters["resets_gap"] == 1
    assert np.array_equal(r.prediction.T_odom_camera, np.eye(4)) and r.T_t_to_s is None
    r = p.feed(drive[11])
    assert r.reset is None and r.T_t_to_s is not None


def test_real_networks_give_depth_in_range_at_the_network_size_with_scaled_K(models, drive, tmp_path):
    ckpt = save_checkpoint(tmp_path / "lite.pt", models)
    p = Perception.from_checkpoint(ckpt, PerceptionConfig(score_threshold=0.0))
    frame = drive[0]
    big = cv2.resize(frame.image, (640, 192))
    K_big = frame.K.copy()
    K_big[:2] *= 2
    r = p.process(frame.stamp_ns, big, K_big, "cam")
    depth = r.prediction.depth
    assert depth.shape == (64, 160) and depth.dtype == np.float32
    assert np.nanmin(depth) >= LITE.min_depth - 1e-4 and np.nanmax(depth) <= LITE.max_depth + 1e-3
    K_net = scale_intrinsics(frame.K, 0.5, 64 / 96)  # K of the 160x64 network input
    np.testing.assert_allclose(r.prediction.K, K_net, rtol=1e-12)
    assert r.prediction.objects and all(o.track_id > 0 for o in r.prediction.objects)
    assert all(o.box2d[2] <= 640 and o.box2d[3] <= 192 for o in r.prediction.objects)  # input image pixels
    assert set(r.timings) == {"prepare", "depth", "pose", "objects", "tracking", "total"}
    # a resolution change: the new intrinsics are rescaled, the pipeline keeps going
    r = p.process(frame.stamp_ns + 100_000_000, frame.image, frame.K, "cam")
    np.testing.assert_allclose(r.prediction.K, K_net, rtol=1e-12)
    assert r.T_t_to_s is not None and p.counters["size_changes"] == 1


def test_shrink_halves_in_exact_2x2_means_while_half_still_covers_then_area_resizes():
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (40, 64, 3), dtype=np.uint8)
    # to exactly half: each output pixel is the mean of its 2x2 block (OpenCV rounds half up)
    half = shrink(image, (32, 20))
    blocks = image.reshape(20, 2, 32, 2, 3).astype(np.float64).mean(axis=(1, 3))
    np.testing.assert_array_equal(half, np.floor(blocks + 0.5).astype(np.uint8))
    # 64x40 -> 30x9: halved once (32x20; 16x10 would not cover 30 wide), then area-resized
    want = cv2.resize(cv2.resize(image, (32, 20), interpolation=cv2.INTER_AREA), (30, 9), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(shrink(image, (30, 9)), want)
    # 64x40 -> 12x9: halved twice (16x10 covers it), then area-resized
    area = lambda im, size: cv2.resize(im, size, interpolation=cv2.INTER_AREA)  # noqa: E731
    np.testing.assert_array_equal(shrink(image, (12, 9)), area(area(area(image, (32, 20)), (16, 10)), (12, 9)))
    # an odd side is never halved: the direct area resize
    odd = image[:39]
    np.testing.assert_array_equal(shrink(odd, (30, 9)), cv2.resize(odd, (30, 9), interpolation=cv2.INTER_AREA))


def test_a_large_frame_is_shrunk_once_so_it_gives_its_shrunk_copys_prediction_in_its_own_pixels(drive):
    """A frame 2.5 times ObjectNet's input is shrunk to that input once (`shrink`) and DepthNet's input resized
    from it, so it predicts exactly what the pre-shrunk frame (K scaled) does: the same depth, odometry and
    cuboids, with the 2D boxes in the large frame's pixels. (Resized straight to DepthNet's input, its depth
    would differ.)"""
    config = dataclasses.replace(LITE, objects=dataclasses.replace(LITE.objects, input_size=(320, 96))).validate()
    torch.manual_seed(0)
    two_sizes = build_models(config)  # ObjectNet at twice DepthNet's 160x64, as in the demo's models
    two_sizes.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in drive])
    objects_size = config.objects_input_size
    large_size = (objects_size[0] * 5 // 2, objects_size[1] * 5 // 2)
    runs = {}
    for name in ("large", "shrunk"):
        p = Perception(two_sizes, PerceptionConfig(score_threshold=0.0))
        for frame in drive[:3]:
            image = cv2.resize(frame.image, large_size, interpolation=cv2.INTER_CUBIC)
            K = scale_intrinsics(frame.K, 2.5, 2.5)
            if name == "shrunk":
                image = shrink(image, tuple(objects_size))
                K = frame.K
            r = p.process(frame.stamp_ns, image, K, "cam")
        runs[name] = r.prediction
    large, shrunk = runs["large"], runs["shrunk"]
    np.testing.assert_array_equal(large.depth, shrunk.depth)
    np.testing.assert_allclose(large.T_odom_camera, shrunk.T_odom_camera, atol=1e-9)
    assert len(large.objects) == len(shrunk.objects) > 0
    for a, b in zip(large.objects, shrunk.objects):
        np.testing.assert_allclose(a.center, b.center, rtol=1e-9)
        np.testing.assert_allclose(a.box2d, b.box2d * 2.5, rtol=1e-9)


def test_depth_and_pose_only_and_bf16_channels_last(models, drive):
    cfg = PerceptionConfig(objects=False, precision="bf16", channels_last=True)
    p = Perception(build_models(LITE), cfg)  # no fitted anchors needed without objects
    for frame in drive[:2]:
        r = p.process(frame.stamp_ns, frame.image, frame.K, frame.frame_id)
    assert r.prediction.objects == [] and r.T_t_to_s.shape == (4, 4)
    assert np.isfinite(r.prediction.depth).all()


def test_bad_input_and_settings_are_rejected_clearly(models, drive):
    with pytest.raises(ValueError, match="no fitted anchors"):
        Perception(build_models(LITE), PerceptionConfig())
    with pytest.raises(ValueError, match=r"unknown key\(s\) perception\.windw"):
        PerceptionConfig.from_dict({"windw": 3})
    with pytest.raises(ValueError, match="device"):
        PerceptionConfig(device="tpu").validate()
    p = Perception(models, PerceptionConfig(objects=False))
    frame = drive[0]
    with pytest.raises(ValueError, match="uint8 RGB"):
        p.process(0, frame.image.astype(np.float32), frame.K, "cam")
    with pytest.raises(ValueError, match="intrinsics"):
        p.process(0, frame.image, np.zeros((3, 3)), "cam")


def test_colorize_depth_is_warm_near_and_black_where_invalid():
    depth = np.array([[1.0, 50.0], [np.nan, 0.0]], dtype=np.float32)
    rgb = colorize_depth(depth)
    assert rgb.shape == (2, 2, 3) and rgb.dtype == np.uint8
    assert rgb[0, 0].astype(int).sum() > rgb[0, 1].astype(int).sum()  # near is bright/warm on magma
    assert (rgb[1] == 0).all()


def test_objects_that_agree_with_no_camera_scale_leave_the_scale_alone_and_are_moving(models):
    from objdepth_ros.records import ObjectBox

    p = Perception(models, PerceptionConfig(scale_source="motion"))
    size, box = np.array([4.0, 1.5, 1.7]), np.array([10.0, 10.0, 50.0, 40.0])
    src = ObjectBox("Car", 3, np.array([0.0, 1.0, 20.0]), size, 0.0, box)
    tgt = ObjectBox("Car", -1, np.array([5.0, 1.0, 19.0]), size, 0.0, box)  # crossed 5 m in 0.1 s
    T_raw = np.eye(4)
    T_raw[2, 3] = 1.0  # implied camera translation (-5, 0, 1): scale 1 fits its z, nothing fits its x
    T = p._correct_scale(T_raw, [(tgt, src)], 0.1)
    assert p.scale == 1.0 and p.counters["scale_updates"] == 0
    np.testing.assert_array_equal(T, T_raw)
    p._label_motion(T, [(tgt, src)], 0.1)
    assert tgt.track_id == 3 and tgt.moving is True
    # V = L_s^-1 T L_t moves the centre by (5, 0, 0): 50 m/s
    assert p._speeds[3] == pytest.approx(50.0)


def test_detections_with_non_finite_geometry_are_dropped_and_counted(models):
    from objdepth_ros.records import ObjectBox

    p = Perception(models, PerceptionConfig())
    good = ObjectBox("Car", -1, np.array([0.0, 1.0, 20.0]), np.array([4.0, 1.5, 1.7]), 0.1, np.array([1.0, 2, 3, 4]))
    bad = [dataclasses.replace(good, center=np.array([np.nan, 1.0, 20.0])),
           dataclasses.replace(good, size=np.array([np.inf, 1.5, 1.7])),
           dataclasses.replace(good, size=np.array([0.0, 1.5, 1.7])),
           dataclasses.replace(good, rotation_y=float("nan"))]
    assert p._valid_objects([bad[0], good, *bad[1:]]) == [good]
    assert p.counters["objects_invalid"] == 4


def test_warm_up_runs_the_networks_without_touching_the_state(models):
    p = Perception(models, PerceptionConfig(score_threshold=0.0))
    assert p.warm_up() > 0
    assert len(p.window) == 0 and p.counters["frames"] == 0 and p._last_stamp is None
    assert np.array_equal(p._T_odom, np.eye(4)) and p._next_track == 1
