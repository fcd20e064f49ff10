"""Camera-appearance augmentation (sim-to-real): exact on hand-computed pixels, off by default, per-frame noise."""

import numpy as np
import pytest

from objdepth_ros.train.augment import AugmentConfig, JitterParams, camera_appearance, color_jitter


def grey(value: float, h: int = 8, w: int = 12) -> np.ndarray:
    return np.full((h, w, 3), value, np.float32)


def test_off_is_the_identity_and_the_paper_form_draws_what_it_always_drew():
    img = grey(0.3)
    assert camera_appearance(img, JitterParams()) is img
    cfg = AugmentConfig()
    p = JitterParams.sample(np.random.default_rng(7), cfg)
    u = np.random.default_rng(7).uniform(-1.0, 1.0, size=4)
    assert (p.brightness, p.contrast, p.saturation, p.hue) == pytest.approx(
        (1 + 0.2 * u[0], 1 + 0.2 * u[1], 1 + 0.2 * u[2], 0.1 * u[3]))
    assert (p.gamma, p.gains, p.vignetting, p.blur_sigma, p.noise_std) == (1.0, (1.0, 1.0, 1.0), 0.0, 0.0, 0.0)


def test_gamma_and_white_balance_are_exact():
    out = camera_appearance(grey(0.25), JitterParams(gamma=2.0))
    assert np.allclose(out, 0.0625)
    out = camera_appearance(grey(0.5), JitterParams(gains=(1.2, 1.0, 0.5)))
    assert np.allclose(out[..., 0], 0.6) and np.allclose(out[..., 1], 0.5) and np.allclose(out[..., 2], 0.25)
    assert camera_appearance(grey(0.9), JitterParams(gains=(1.5, 1.0, 1.0))).max() == 1.0  # clipped


def test_vignetting_darkens_the_corners_not_the_centre():
    out = camera_appearance(grey(0.5, 9, 13), JitterParams(vignetting=0.4))
    assert out[4, 6, 0] == pytest.approx(0.5)
    assert out[0, 0, 0] < out[4, 0, 0] < 0.5


def test_noise_is_reproducible_and_differs_between_the_frames_of_a_window():
    p = JitterParams(noise_std=0.05, noise_seed=3)
    a0, a1 = camera_appearance(grey(0.5), p, 0), camera_appearance(grey(0.5), p, 1)
    assert np.array_equal(a0, camera_appearance(grey(0.5), p, 0))
    assert not np.array_equal(a0, a1)
    assert abs(float((a0 - 0.5).std()) - 0.05) < 0.02


def test_sampled_appearance_is_within_the_configured_ranges_and_runs_after_the_jitter():
    cfg = AugmentConfig(gamma=0.3, white_balance=0.1, vignetting=0.3, blur_sigma=1.0, noise_std=0.02)
    for seed in range(20):
        p = JitterParams.sample(np.random.default_rng(seed), cfg)
        assert np.exp(-0.3) <= p.gamma <= np.exp(0.3)
        assert all(0.9 <= g <= 1.1 for g in p.gains)
        assert 0 <= p.vignetting <= 0.3 and 0 <= p.blur_sigma <= 1.0 and 0 <= p.noise_std <= 0.02
    p = JitterParams(gamma=2.0)
    assert np.allclose(color_jitter(grey(0.5), p), 0.25)


def test_objectnet_pretraining_frames_take_the_appearance_only_when_asked():
    from objdepth_ros.synth.config import config_from_dict
    from objdepth_ros.synth.world import generate_drive
    from objdepth_ros.train.frame_cache import FrameStore
    from objdepth_ros.train.windows import FrameDataset

    frames = list(generate_drive(config_from_dict({"frames": 2, "camera": {"width": 128, "height": 64}}), 1))
    store = FrameStore.from_frames(frames, (128, 64))
    plain = FrameDataset([store], flip_p=0.0)
    aug = FrameDataset([store], flip_p=0.0, appearance=AugmentConfig(color_p=1.0, gamma=0.5, noise_std=0.05))
    a, b = plain[0], aug[0]
    assert np.array_equal(a["image"].numpy(), (store.images[0].astype(np.float32) / 255.0).transpose(2, 0, 1))
    assert not np.allclose(a["image"].numpy(), b["image"].numpy())
    assert [o.center.tolist() for o in a["boxes"]] == [o.center.tolist() for o in b["boxes"]]  # geometry unchanged
    assert np.array_equal(aug[0]["image"].numpy(), b["image"].numpy())  # the same draw for the same item
