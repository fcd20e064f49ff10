"""SSIM, photometric error, smoothness and the multi-scale photometric loss against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from objdepth_ros.selfsup.losses import (
    PhotometricConfig,
    box_mean3,
    photometric_error,
    photometric_loss,
    smoothness_loss,
    ssim,
)

C1, C2 = 0.01**2, 0.03**2


def _ssim_window(x: np.ndarray, y: np.ndarray) -> float:
    """Dissimilarity of one 3x3 window, written out (population statistics, as mean pooling computes)."""
    mx, my = x.mean(), y.mean()
    vx, vy, cxy = ((x - mx) ** 2).mean(), ((y - my) ** 2).mean(), ((x - mx) * (y - my)).mean()
    s = (2 * mx * my + C1) * (2 * cxy + C2) / ((mx**2 + my**2 + C1) * (vx + vy + C2))
    return float(np.clip((1 - s) / 2, 0, 1))


def test_ssim_constant_images():
    x = torch.full((1, 1, 4, 5), 0.2, dtype=torch.float64)
    y = torch.full((1, 1, 4, 5), 0.6, dtype=torch.float64)
    expected = (1 - (2 * 0.2 * 0.6 + C1) / (0.2**2 + 0.6**2 + C1)) / 2  # variances 0: the C2 factor is 1
    np.testing.assert_allclose(ssim(x, y).numpy(), expected, rtol=1e-12)
    np.testing.assert_allclose(ssim(x, x).numpy(), 0.0, atol=1e-15)


def test_ssim_textured_centre_and_reflected_corner():
    rng = np.random.default_rng(0)
    x, y = rng.random((4, 5)), rng.random((4, 5))
    out = ssim(torch.tensor(x)[None, None], torch.tensor(y)[None, None])[0, 0].numpy()
    assert out[1, 1] == pytest.approx(_ssim_window(x[0:3, 0:3], y[0:3, 0:3]), rel=1e-12)
    r, c = [1, 0, 1], [1, 0, 1]  # reflection padding: the window of pixel (0, 0) is rows/cols (1, 0, 1)
    assert out[0, 0] == pytest.approx(_ssim_window(x[np.ix_(r, c)], y[np.ix_(r, c)]), rel=1e-12)
    r, c = [2, 3, 2], [3, 4, 3]  # bottom-right corner
    assert out[3, 4] == pytest.approx(_ssim_window(x[np.ix_(r, c)], y[np.ix_(r, c)]), rel=1e-12)


def test_box_mean3_is_3x3_mean_pooling_forward_and_backward():
    x = torch.rand(2, 3, 5, 7, dtype=torch.float64, requires_grad=True)
    ours = box_mean3(x)
    ref = torch.nn.functional.avg_pool2d(x, 3, 1)
    torch.testing.assert_close(ours, ref, rtol=1e-12, atol=1e-14)
    weights = torch.rand_like(ref)
    (g_ours,) = torch.autograd.grad((ours * weights).sum(), x)
    (g_ref,) = torch.autograd.grad((ref * weights).sum(), x)
    torch.testing.assert_close(g_ours, g_ref, rtol=1e-12, atol=1e-14)


def test_photometric_error_weights():
    a = torch.full((1, 3, 3, 3), 0.2, dtype=torch.float64)
    b = torch.full((1, 3, 3, 3), 0.6, dtype=torch.float64)
    s = (1 - (2 * 0.2 * 0.6 + C1) / (0.2**2 + 0.6**2 + C1)) / 2
    np.testing.assert_allclose(photometric_error(a, b).numpy(), 0.85 * s + 0.15 * 0.4, rtol=1e-12)
    assert photometric_error(a, b).shape == (1, 1, 3, 3)


def test_smoothness_hand_computed():
    d = torch.tensor([[1.0, 2.0, 3.0]] * 2, dtype=torch.float64)[None, None]  # mean 2: d* = 0.5, 1, 1.5
    flat = torch.zeros(1, 3, 2, 3, dtype=torch.float64)
    assert smoothness_loss(d, flat).item() == pytest.approx(0.5, rel=1e-6)  # |dx d*| = 0.5, dy = 0
    ramp = torch.tensor([0.0, 0.3, 0.6], dtype=torch.float64).expand(1, 3, 2, 3)
    assert smoothness_loss(d, ramp).item() == pytest.approx(0.5 * np.exp(-0.3), rel=1e-6)
    assert smoothness_loss(torch.full_like(d, 7.0), ramp).item() == 0.0
    assert smoothness_loss(2 * d, ramp).item() == pytest.approx(smoothness_loss(d, ramp).item())  # scale-free


def _shift_scene(H: int = 16, W: int = 24, depth: float = 10.0, fx: float = 10.0):
    """Target with random texture; a source seen by a camera 1 m to the right, i.e. shifted 1 px."""
    torch.manual_seed(0)
    target = torch.rand(1, 3, H, W, dtype=torch.float64)
    source = torch.empty_like(target)
    source[..., 1:] = target[..., :-1]  # I_s(u) = I_t(u - 1)
    source[..., 0] = torch.rand(1, 3, H, dtype=torch.float64)
    K = torch.tensor([[[fx, 0, W / 2], [0, fx, H / 2], [0, 0, 1]]], dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)[None].clone()
    T[0, 0, 3] = depth / fx  # shift of exactly 1 px at `depth`
    return target, source, torch.full((1, 1, H, W), depth, dtype=torch.float64), K, T


def test_photometric_loss_exact_warp_min_and_out_of_view():
    target, source, depth, K, T = _shift_scene()
    H, W = target.shape[-2:]
    cfg = PhotometricConfig(identity_noise=0.0)
    depths = [depth[..., :: 2**s, :: 2**s] for s in range(4)]  # a constant depth at every scale
    out = photometric_loss(target, source[:, None], depths, K, T[:, None], config=cfg)
    m = out.min_loss[0, 0]
    np.testing.assert_allclose(m[:, : W - 2].numpy(), 0.0, atol=1e-12)  # exact reprojection
    assert (m[:, W - 1] > 0).all()  # leaves the image: only the identity error is left, never the warp
    identity = photometric_error(source, target)[0, 0]
    np.testing.assert_allclose(m[:, W - 1].numpy(), identity[:, W - 1].numpy(), rtol=1e-12)
    assert not out.automask[0, 0, :, : W - 2].any() and out.automask[0, 0, :, W - 1].all()
    assert out.parts["smoothness"].item() == 0.0  # constant depth
    assert out.total.item() == pytest.approx(m.mean().item(), rel=1e-12)  # same map at all 4 scales

    # Without automasking the out-of-view column is left out of the mean.
    cfg = PhotometricConfig(identity_noise=0.0, automask=False)
    out = photometric_loss(target, source[:, None], depths[:1], K, T[:, None], config=cfg)
    assert out.min_loss[0, 0, :, W - 1].min().item() >= 10.0
    assert out.total.item() == pytest.approx(out.min_loss[0, 0, :, : W - 1].mean().item(), rel=1e-12)


def test_per_pixel_minimum_over_sources_and_automask():
    target, source, depth, K, T = _shift_scene()
    cfg = PhotometricConfig(identity_noise=0.0)
    # Source 2 is the target itself, seen from the same place: its identity error is 0 everywhere.
    sources = torch.stack([source, target], 1)
    Ts = torch.stack([T, torch.eye(4, dtype=torch.float64)[None]], 1)
    out = photometric_loss(target, sources, [depth], K, Ts, config=cfg)
    np.testing.assert_allclose(out.min_loss.numpy(), 0.0, atol=1e-12)
    assert out.synthesized.shape == (1, 2, 3, *target.shape[-2:])
    # A wrong pose for source 1: the pixelwise min then comes from the good source 2 (identity, automasked).
    bad = Ts.clone()
    bad[0, 0, 0, 3] = -1.0
    out = photometric_loss(target, sources, [depth], K, bad, config=PhotometricConfig(identity_noise=0.0))
    assert out.automask.all() and out.total.item() == pytest.approx(0.0, abs=1e-12)


def test_camera_candidates_let_a_wrong_object_motion_do_no_harm():
    target, source, depth, K, T = _shift_scene()
    H, W = target.shape[-2:]
    # one object over rows 4-9, columns 6-13, whose detected motion is wrong: 3 px sideways in the source
    slot_map = torch.zeros(1, H, W, dtype=torch.long)
    slot_map[0, 4:10, 6:14] = 1
    L_t = torch.eye(4, dtype=torch.float64)[None, None].clone()
    L_t[0, 0, 2, 3] = 10.0
    L_s = L_t.clone()[:, None]
    L_s[0, 0, 0, 0, 3] += 3.0
    valid = torch.ones(1, 1, 1, dtype=torch.bool)

    def loss(**kwargs):
        cfg = PhotometricConfig(identity_noise=0.0, **kwargs)
        return photometric_loss(target, source[:, None], [depth], K, T[:, None], L_t, L_s, valid, slot_map, config=cfg)

    objects, camera = loss(), loss(use_objects=False)
    both = loss(camera_candidates=True)
    assert (objects.min_loss[0, 0, 4:10, 6:14] > 1e-3).all()  # the wrong object warp costs error on its pixels
    np.testing.assert_allclose(camera.min_loss[0, 0, :, : W - 2].numpy(), 0.0, atol=1e-12)  # the true motion
    # the minimum over the union of candidates is the smaller of the two minima, pixel by pixel
    np.testing.assert_allclose(both.min_loss.numpy(), torch.minimum(objects.min_loss, camera.min_loss).numpy(),
                               rtol=0, atol=0)
    assert both.total.item() == pytest.approx(camera.total.item(), rel=1e-12)  # here the camera warp is exact
    assert (both.synthesized == objects.synthesized).all()  # the pictures keep the object-aware view
    valid[:] = False  # no object warped: the object-aware view is the camera's, the extra candidate is skipped
    np.testing.assert_allclose(loss(camera_candidates=True).min_loss.numpy(), camera.min_loss.numpy(), rtol=0, atol=0)


def test_scale_weights_and_bad_inputs():
    target, source, depth, K, T = _shift_scene()
    rng = torch.Generator().manual_seed(1)
    depths = [depth[..., :: 2**s, :: 2**s] * (1 + 0.1 * torch.rand(depth[..., :: 2**s, :: 2**s].shape, generator=rng,
                                                                        dtype=torch.float64)) for s in range(2)]
    out = photometric_loss(target, source[:, None], depths, K, T[:, None], config=PhotometricConfig(identity_noise=0))
    small = torch.nn.functional.interpolate(target, size=depths[1].shape[-2:], mode="area")
    expected = (1e-3 * smoothness_loss(1 / depths[0], target) + 1e-3 / 2 * smoothness_loss(1 / depths[1], small)) / 2
    assert out.parts["smoothness"].item() == pytest.approx(expected.item(), rel=1e-12)
    # with the decoder's disparities (Monodepth2), those are smoothed instead; the appearance is unchanged
    disps = [torch.rand(d.shape, generator=rng, dtype=torch.float64) for d in depths]
    with_disp = photometric_loss(target, source[:, None], depths, K, T[:, None],
                                 config=PhotometricConfig(identity_noise=0), disps=disps)
    expected = (1e-3 * smoothness_loss(disps[0], target) + 1e-3 / 2 * smoothness_loss(disps[1], small)) / 2
    assert with_disp.parts["smoothness"].item() == pytest.approx(expected.item(), rel=1e-12)
    assert with_disp.parts["appearance"].item() == out.parts["appearance"].item()
    with pytest.raises(ValueError, match="T must be"):
        photometric_loss(target, source[:, None], depths, K, T)
    with pytest.raises(ValueError, match="sources must be"):
        photometric_loss(target, source, depths, K, T[:, None])
