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
