"""Scale from the camera height: exact on a flat road, robust to what stands on it, and on a rendered drive."""

import numpy as np
import pytest

from objdepth_ros.runtime.ground_scale import ground_scale, road_height
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import SynthWorld

K = np.array([[200.0, 0.0, 96.0], [0.0, 200.0, 20.0], [0.0, 0.0, 1.0]])


def flat_road(height: float, h: int = 64, w: int = 192) -> np.ndarray:
    """Camera z of a level road `height` below the camera (NaN at and above the horizon)."""
    v = np.arange(h, dtype=np.float64)[:, None] - K[1, 2]
    with np.errstate(divide="ignore"):
        z = np.where(v > 0, height * K[1, 1] / np.where(v > 0, v, 1.0), np.nan)
    return np.repeat(z, w, axis=1)


def test_flat_road_gives_the_exact_factor():
    depth = flat_road(1.65)
    assert road_height(depth, K) == pytest.approx(1.65, rel=1e-12)
    assert ground_scale(depth * 0.5, K, 1.65) == pytest.approx(2.0, rel=1e-12)
    assert ground_scale(depth * 3.0, K, 1.65) == pytest.approx(1 / 3, rel=1e-12)


def test_a_minority_of_object_pixels_in_the_band_barely_moves_it():
    depth = flat_road(1.65)
    depth[58:, 60:75] = 4.0  # a pole or a car's corner: 15 of the 77 band columns, nearer than the road
    assert ground_scale(depth, K, 1.65) == pytest.approx(1.0, abs=0.03)


def test_a_car_stopped_ahead_is_left_out_by_its_detected_box():
    """A car's rear across most of the band, 4 m ahead: as road it would read 0.5x too low and the scale 2x
    too high; its detected 2D box takes it out, and the road beside it gives the exact factor."""
    depth = flat_road(1.65)
    depth[44:, 64:125] = 4.0  # the band is rows 54-63, columns 57-133: the car covers 61 of its 77 columns
    assert ground_scale(depth, K, 1.65) > 1.9
    beside = ground_scale(depth, K, 1.65, exclude=np.array([[63.5, 43.5, 124.5, 63.5]]))
    assert beside == pytest.approx(1.0, rel=1e-12)
    # a box over the whole band leaves no road: no estimate rather than a wrong one
    assert ground_scale(depth, K, 1.65, exclude=np.array([[0.0, 0.0, 191.0, 63.0]])) is None


def test_no_road_below_the_horizon_gives_none():
    depth = np.full((64, 192), 10.0)
    K_high = K.copy()
    K_high[1, 2] = 70.0  # principal point below the image: every row is above the horizon
    assert road_height(depth, K_high) is None
    assert ground_scale(np.full((64, 192), np.nan), K, 1.65) is None
    with pytest.raises(ValueError, match="camera height"):
        ground_scale(depth, K, 0.0)


def test_rendered_drive_ground_truth_is_at_the_camera_height():
    cfg = config_from_dict({"frames": 3, "camera": {"width": 192, "height": 64}})
    world = SynthWorld(cfg, seed=5)
    for k in range(3):
        frame = world.render(k)
        assert ground_scale(frame.depth, frame.K, cfg.camera.height_m) == pytest.approx(1.0, abs=0.03)


def test_perception_with_the_ground_source_makes_a_shrunk_depth_and_translation_metric():
    import dataclasses

    import cv2
    import torch

    from objdepth_ros.model.config import ModelConfig
    from objdepth_ros.model.networks import build_models
    from objdepth_ros.runtime.perception import Perception, PerceptionConfig
    from objdepth_ros.synth.world import generate_drive

    drive = list(generate_drive(config_from_dict({"frames": 6, "camera": {"width": 320, "height": 96}}), 3))
    lite = dataclasses.replace(ModelConfig.from_yaml("config/model_lite.yaml"), input_size=(160, 64)).validate()
    torch.manual_seed(0)
    models = build_models(lite)
    shrink = 0.6  # DepthNet and PoseNet both at 0.6 of metric: one factor, which the road must recover

    class Shrunk(Perception):
        def feed(self, frame):
            self.prev, self.cur = getattr(self, "cur", None), frame
            return self.process(frame.stamp_ns, frame.image, frame.K, frame.frame_id)

        def _depth(self, x):
            gt = np.nan_to_num(self.cur.depth, nan=80.0)
            return cv2.resize(gt, self.input_size, interpolation=cv2.INTER_NEAREST) * np.float32(shrink)

        def _pose(self, previous, current):
            T = np.linalg.inv(self.prev.T_odom_camera) @ self.cur.T_odom_camera
            T[:3, 3] *= shrink
            return T

    # the translation fit (consistent_translation) is tested on its own; here depth and translation share the
    # factor exactly, so the ground scale alone must make both metric
    p = Shrunk(models, PerceptionConfig(scale_source="ground", objects=False, camera_height=1.65,
                                        consistent_translation=False))
    for k, frame in enumerate(drive):
        r = p.feed(frame)
        assert r.scale == pytest.approx(1 / shrink, rel=0.03), k  # from the first frame: no motion, no object
        T_gt = np.linalg.inv(drive[0].T_odom_camera) @ frame.T_odom_camera
        np.testing.assert_allclose(r.prediction.T_odom_camera[:3, 3], T_gt[:3, 3], atol=0.03 * max(k, 1))
    with pytest.raises(ValueError, match="camera_height"):
        PerceptionConfig(scale_source="ground", camera_height=0.0).validate()


def test_perception_leaves_the_detected_car_ahead_out_of_the_road_band():
    """The node's ground source passes ObjectNet's 2D boxes (pixels of the image as received) to the band in
    DepthNet's pixels: a car stopped right ahead, detected, leaves the scale metric; undetected, it pulls it."""
    import dataclasses

    import torch

    from objdepth_ros.geometry.camera import scale_intrinsics
    from objdepth_ros.model.config import ModelConfig
    from objdepth_ros.model.networks import build_models
    from objdepth_ros.records import ObjectBox
    from objdepth_ros.runtime.perception import Perception, PerceptionConfig
    from objdepth_ros.synth.world import generate_drive

    drive = list(generate_drive(config_from_dict({"frames": 2, "camera": {"width": 320, "height": 96}}), 3))
    lite = dataclasses.replace(ModelConfig.from_yaml("config/model_lite.yaml"), input_size=(160, 64)).validate()
    torch.manual_seed(0)
    models = build_models(lite)
    models.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in drive])
    car_image = np.array([120.0, 60.0, 220.0, 95.0])  # the car's 2D box in the 320x96 image

    class CarAhead(Perception):
        detected = True

        def _depth(self, x):  # a level road 1.65 m down at DepthNet's 160x64, with the car's rear 4 m ahead
            K_d = scale_intrinsics(drive[0].K, 160 / 320, 64 / 96)
            v = np.arange(64, dtype=np.float64)[:, None] - K_d[1, 2]
            road = np.where(v > 0, 1.65 * K_d[1, 1] / np.where(v > 0, v, 1.0), 80.0)
            depth = np.repeat(road, 160, axis=1).astype(np.float32)
            depth[30:, 60:110] = 4.0  # car_image's box at half the width and 2/3 the height
            return depth

        def _pose(self, previous, current):
            return np.eye(4)

        def _objects(self, image, K, image_size):
            car = ObjectBox("Car", -1, np.array([0.0, 0.8, 6.0]), np.array([4.0, 1.5, 1.8]), 0.0, car_image.copy())
            return [car] if self.detected else []

    p = CarAhead(models, PerceptionConfig(scale_source="ground", consistent_translation=False))
    assert p.process(drive[0].stamp_ns, drive[0].image, drive[0].K, "cam").scale == pytest.approx(1.0, rel=1e-6)
    p = CarAhead(models, PerceptionConfig(scale_source="ground", consistent_translation=False))
    p.detected = False
    assert p.process(drive[0].stamp_ns, drive[0].image, drive[0].K, "cam").scale > 1.3
