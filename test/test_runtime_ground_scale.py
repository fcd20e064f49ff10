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
