"""Object motion V (Eq. 1), the scale loss, and the static test on an exact integer-shift scene."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from objdepth_ros.geometry.cuboid import object_pose
from objdepth_ros.geometry.se3 import make_transform, transform_from_parameters
from objdepth_ros.selfsup.motion import (
    SCALE_LOSS_WEIGHT,
    StaticTestConfig,
    depth_scale_loss,
    masked_median,
    motion_magnitude,
    object_motion,
    scale_loss,
    static_test,
)

DT = torch.float64


def _poses(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    T = transform_from_parameters(0.1 * torch.randn(2, 3, generator=g, dtype=DT), torch.randn(2, 3, generator=g,
                                                                                               dtype=DT))
    L_t = object_pose(torch.randn(2, 3, 3, generator=g, dtype=DT) * 5, torch.randn(2, 3, generator=g, dtype=DT))
    return g, T, L_t


def test_object_motion_identity_for_static_and_recovers_motion():
    g, T, L_t = _poses()
    L_s = T[:, None] @ L_t  # static: the object stays where it is in the world
    V = object_motion(T[:, None], L_s, L_t)
    np.testing.assert_allclose(V.numpy(), np.broadcast_to(np.eye(4), V.shape), atol=1e-12)
    V0 = transform_from_parameters(torch.tensor([0.0, 0.2, 0.0], dtype=DT), torch.tensor([1.5, 0.0, 0.0], dtype=DT))
    L_s = T[:, None] @ L_t @ torch.linalg.inv(V0)  # from Eq. 1: L_t = T^-1 L_s V
    np.testing.assert_allclose(object_motion(T[:, None], L_s, L_t).numpy(), np.broadcast_to(V0, (2, 3, 4, 4)),
                               atol=1e-12)
    trans, angle = motion_magnitude(object_motion(T[:, None], L_s, L_t))
    np.testing.assert_allclose(trans.numpy(), 1.5, atol=1e-12)
    np.testing.assert_allclose(angle.numpy(), 0.2, atol=1e-12)


def test_scale_loss_zero_for_true_poses_and_linear_in_translation_scale():
    g, T, L_t = _poses(1)
    L_s = T[:, None] @ L_t
    static = torch.tensor([[True, True, False], [False, True, False]])
    L_s_moving = L_s.clone()
    L_s_moving[:, 2, :3, 3] += 3.0  # a moving object: it must not count
    assert scale_loss(T, L_t, L_s_moving, static).item() == pytest.approx(0.0, abs=1e-12)
    for k in (0.5, 2.0):
        Tk = T.clone()
        Tk[:, :3, 3] *= k
        expected = SCALE_LOSS_WEIGHT * (abs(k - 1) * T[:, :3, 3].abs().sum(-1)).mean()
        assert scale_loss(Tk, L_t, L_s_moving, static).item() == pytest.approx(expected.item(), rel=1e-10)


def test_scale_loss_without_static_objects_is_exactly_zero_with_zero_gradient():
    g, T, L_t = _poses(2)
    T = T.clone().requires_grad_()
    L_t = L_t.clone().requires_grad_()
    loss = scale_loss(T, L_t, L_t + 1, torch.zeros(2, 3, dtype=torch.bool), detach_objects=False)
    assert loss.item() == 0.0
    loss.backward()
    assert torch.isfinite(T.grad).all() and T.grad.abs().sum() == 0 and torch.isfinite(L_t.grad).all()
    with pytest.raises(ValueError, match="scale_loss needs"):
        scale_loss(T, L_t, L_t, torch.zeros(2, 2, dtype=torch.bool))


def _translation(x: float) -> torch.Tensor:
    return make_transform(torch.eye(3, dtype=DT), torch.tensor([x, 0.0, 0.0], dtype=DT))


def test_static_test_on_exact_shift_scene():
    """Camera 1 m right over a 10 m plane (1 px); object 1 parked, object 2 drove 1 m more (2 px in total)."""
    H, W = 12, 40
    torch.manual_seed(0)
    world = torch.rand(1, 3, H, W + 4, dtype=DT)  # the texture the source camera sees
    source = world[..., :W]
    target = world[..., 1 : W + 1].clone()  # background and parked car: I_t(u) = I_s(u + 1)
    target[..., 4:12, 21:31] = world[..., 4:12, 23:33]  # the moving car: I_t(u) = I_s(u + 2)
    depth = torch.full((1, 1, H, W), 10.0, dtype=DT)
    K = torch.tensor([[[10.0, 0, W / 2], [0, 10.0, H / 2], [0, 0, 1]]], dtype=DT)
    T = _translation(1.0)[None]
    L_t = object_pose(torch.tensor([[[-1.0, 0, 10], [1.0, 0, 10]]], dtype=DT), torch.zeros(1, 2, dtype=DT))
    L_s = torch.stack([T[0] @ L_t[0, 0], _translation(2.0) @ L_t[0, 1]])[None]
    slot = torch.zeros(1, H, W, dtype=torch.long)
    slot[0, 4:12, 5:15] = 1
    slot[0, 4:12, 21:31] = 2
    res = static_test(target, source, depth, K, T, L_t, L_s, torch.ones(1, 2, dtype=torch.bool), slot)
    assert res.static.tolist() == [[True, False]]
    assert res.error_camera[0, 0].item() == pytest.approx(res.error_object[0, 0].item(), abs=1e-12)
    assert res.error_object[0, 1] < 1e-12 and res.error_camera[0, 1] > 0.3  # exact texture: 0 vs ~0.46
    assert res.pixels[0].tolist() == [80, 80]


def _shift_scene_with(L_s_of):
    """The exact-shift scene (camera 1 m right, 10 m plane, 1 px) with car 1 parked and car 2 moving 1 m
    more; `L_s_of(T, L_t)` gives the detected source poses."""
    H, W = 12, 40
    torch.manual_seed(0)
    world = torch.rand(1, 3, H, W + 4, dtype=DT)
    source = world[..., :W]
    target = world[..., 1 : W + 1].clone()
    target[..., 4:12, 21:31] = world[..., 4:12, 23:33]  # the moving car: I_t(u) = I_s(u + 2)
    depth = torch.full((1, 1, H, W), 10.0, dtype=DT)
    K = torch.tensor([[[10.0, 0, W / 2], [0, 10.0, H / 2], [0, 0, 1]]], dtype=DT)
    T = _translation(1.0)[None]
    L_t = object_pose(torch.tensor([[[-1.0, 0, 10], [1.0, 0, 10]]], dtype=DT), torch.zeros(1, 2, dtype=DT))
    slot = torch.zeros(1, H, W, dtype=torch.long)
    slot[0, 4:12, 5:15] = 1
    slot[0, 4:12, 21:31] = 2
    return target, source, depth, K, T, L_t, L_s_of(T, L_t), torch.ones(1, 2, dtype=torch.bool), slot


def test_static_test_options_on_a_wrong_detection_of_a_parked_car():
    """Car 1 is parked but detected 1 m off in the source frame: its own warp explains its pixels badly
    (large e_obj) while the camera explains them exactly. It is static, and the default test says so; the
    paper's "close enough" read as two-sided, or a cap on e_obj, rejects it (options)."""
    scene = _shift_scene_with(lambda T, L_t: torch.stack([_translation(2.0) @ T[0] @ L_t[0, 0],
                                                           _translation(2.0) @ L_t[0, 1]])[None])
    res = static_test(*scene)
    assert res.error_camera[0, 0] < 1e-12 and res.error_object[0, 0] > 0.1
    assert res.error_background[0] < 0.05  # exact but for the SSIM windows that straddle the mover's outline
    assert res.static.tolist() == [[True, False]]
    two_sided = static_test(*scene, StaticTestConfig(two_sided=True))
    capped = static_test(*scene, StaticTestConfig(max_object_error=0.05, max_background_ratio=None))
    assert two_sided.static.tolist() == capped.static.tolist() == [[False, False]]


def test_a_mover_with_a_noisy_detection_fails_the_background_rule():
    """Car 2 moves (the camera warp misplaces its pixels: e_cam 0.46) and its detection is off by 3 m, so its
    own warp is no better: the one-sided test alone calls it static; the background rule (e_cam <= 3 x the
    background's error, here 0) does not."""
    scene = _shift_scene_with(lambda T, L_t: torch.stack([T[0] @ L_t[0, 0], _translation(5.0) @ L_t[0, 1]])[None])
    one_sided = static_test(*scene, StaticTestConfig(max_background_ratio=None))
    assert one_sided.error_camera[0, 1] > 0.3 and one_sided.static.tolist() == [[True, True]]
    assert static_test(*scene).static.tolist() == [[True, False]]


def test_the_centre_scale_target_ignores_a_detections_orientation_error():
    """A parked car 20 m away detected with 0.05 rad of extra yaw in the source frame: the paper's
    tran(L_s L_t^-1) moves by about 0.05 x 20 m = 1 m; c_s - R_cam c_t stays the camera translation."""
    T = transform_from_parameters(torch.tensor([[0.0, 0.01, 0.0]], dtype=DT), torch.tensor([[0.1, 0.0, -1.0]],
                                                                                            dtype=DT))
    L_t = object_pose(torch.tensor([[[3.0, 0.8, 20.0]]], dtype=DT), torch.tensor([[0.4]], dtype=DT))
    yaw = object_pose(torch.zeros(1, 1, 3, dtype=DT), torch.tensor([[0.05]], dtype=DT))
    L_s = T[:, None] @ L_t @ yaw  # the right centre, the box turned about it by 0.05 rad
    static = torch.ones(1, 1, dtype=torch.bool)
    assert scale_loss(T, L_t, L_s, static).item() == pytest.approx(0.0, abs=1e-12)
    paper = scale_loss(T, L_t, L_s, static, target="pose", reduce="mean").item() / SCALE_LOSS_WEIGHT
    assert 0.8 < paper < 1.2  # |(I - R_y(0.05)) c_t|_1 ~ 0.05 x (20 + 3)
    assert scale_loss(T, L_t, T[:, None] @ L_t, static, target="pose").item() == pytest.approx(0.0, abs=1e-12)


def test_scale_target_is_the_median_of_the_static_objects_robust_to_a_slow_mover():
    """Three parked cars and one slow mover (0.3 m/frame) that the static test let through: the median
    target is the camera translation exactly; the paper's mean is pulled by 0.3 / 4 on one axis."""
    g, T, L_t = _poses(3)
    L_t = object_pose(torch.randn(2, 4, 3, generator=g, dtype=DT) * 5, torch.randn(2, 4, generator=g, dtype=DT))
    L_s = T[:, None] @ L_t
    L_s[:, 3] = _translation(0.3) @ L_s[:, 3]  # the slow mover
    static = torch.ones(2, 4, dtype=torch.bool)
    assert scale_loss(T, L_t, L_s, static).item() == pytest.approx(0.0, abs=1e-12)
    assert scale_loss(T, L_t, L_s, static, reduce="mean").item() == pytest.approx(SCALE_LOSS_WEIGHT * 0.3 / 4,
                                                                                   rel=1e-9)


def test_masked_median_even_odd_and_empty():
    v = torch.tensor([[[1.0], [5.0], [3.0], [100.0]], [[2.0], [4.0], [0.0], [0.0]]], dtype=DT)
    mask = torch.tensor([[True, True, True, False], [True, True, False, False]])
    np.testing.assert_allclose(masked_median(v, mask).numpy(), [[3.0], [3.0]])
    assert masked_median(v, torch.zeros(2, 4, dtype=torch.bool)).abs().sum() == 0


def _translation_poses(t_cam: list[list[float]], implied: list[list[list[float]]]):
    """T with identity rotation and translations t_cam (B, 3); objects at distinct centres whose implied camera
    translation (centre form, c_s - c_t) is `implied` (B, N, 3)."""
    B, N = len(implied), len(implied[0])
    T = torch.eye(4, dtype=torch.float64).repeat(B, 1, 1)
    T[:, :3, 3] = torch.tensor(t_cam, dtype=torch.float64)
    L_t = torch.eye(4, dtype=torch.float64).repeat(B, N, 1, 1)
    L_t[..., :3, 3] = torch.arange(B * N * 3, dtype=torch.float64).reshape(B, N, 3) + 10.0
    L_s = L_t.clone()
    L_s[..., :3, 3] += torch.tensor(implied, dtype=torch.float64)
    return T, L_t, L_s


def test_batch_pooled_scale_loss_is_one_median_scale_for_the_batch():
    # pair 0 moves 1 m along x, pair 1 2 m; the static objects imply 1.5x, 2x (with 0.7 m of sideways noise,
    # which the projection ignores) and an outlier 10x; a fourth object is not static and must not count
    T, L_t, L_s = _translation_poses([[1, 0, 0], [2, 0, 0]],
                                     [[[1.5, 0, 0], [2.0, 0.7, 0]], [[20.0, 0, 0], [-50.0, 3, 3]]])
    static = torch.tensor([[True, True], [True, False]])
    T.requires_grad_()
    loss = scale_loss(T, L_t, L_s, static, weight=1.0, pooling="batch")
    # median of (1.5, 2, 10) = 2: |1 - 2| * 1 and |2 - 4| over the two pairs
    assert loss.item() == pytest.approx((1.0 + 2.0) / 2, rel=1e-12)
    loss.backward()
    g = T.grad[:, :3, 3]
    assert g[:, 1:].abs().max() == 0 and (g[:, 0] < 0).all()  # only the scale along the motion, upwards
    paired = scale_loss(T.detach(), L_t, L_s, static, weight=1.0).item()
    assert paired == pytest.approx((0.75 + 0.35 + 18.0) / 2, rel=1e-12)  # per pair: per-axis medians (1.75, 0.35, 0)
    assert scale_loss(T.detach(), L_t, L_s, torch.zeros_like(static), pooling="batch").item() == 0.0
    with pytest.raises(ValueError, match="pooling"):
        scale_loss(T.detach(), L_t, L_s, static, pooling="frame")


@pytest.mark.parametrize("push", ["depth", "both"])
def test_depth_scale_loss_moves_log_depth_and_translation_alike_by_the_hand_computed_step(push):
    depth = torch.tensor([2.0, 4.0, 8.0, 16.0], dtype=torch.float64).reshape(1, 1, 2, 2).requires_grad_()
    t = torch.tensor([[[0.0, 0.0, 0.5], [0.3, 0.0, 0.4]]], dtype=torch.float64, requires_grad=True)
    k = torch.tensor(2.0, dtype=torch.float64)
    loss = depth_scale_loss(depth, t, k, weight=0.1, push=push)
    terms = 2 if push == "both" else 1
    assert float(loss.detach()) == pytest.approx(terms * 0.1 * np.log(2.0), rel=1e-12)  # 0.1 |log 2| per term
    loss.backward()
    # d/dD of 0.1 |log D - c - log 2| at log D = c, mean over 4 pixels: -0.1 / (4 D): every log depth steps alike
    np.testing.assert_allclose((depth.grad * depth).detach().numpy().ravel(), [-0.025] * 4, rtol=1e-12)
    if push == "depth":
        assert t.grad is None or float(t.grad.abs().max()) == 0.0
    else:  # along each translation, -0.1 / (2 |t|) per unit of log |t|: the same step as the depth's
        g, tv = t.grad, t.detach()
        np.testing.assert_allclose((g * tv).sum(-1).numpy().ravel(), [-0.05, -0.05], rtol=1e-12)
        perpendicular = g - (g * tv).sum(-1, keepdim=True) * tv / (tv * tv).sum(-1, keepdim=True)
        assert float(perpendicular.abs().max()) < 1e-15  # the direction of t is left alone
    with pytest.raises(ValueError, match="loss.scale_push"):
        depth_scale_loss(depth, t, k, weight=0.1, push="translation")


def test_the_papers_mean_scale_loss_and_its_exact_gradient_into_undetached_object_poses():
    """Two static objects (identity rotations, so tran(L_s L_t^-1) = c_s - c_t) imply (1.2, 0, 0.1) and
    (0.6, 0.2, -0.1); the camera moved (1, 0, 0). The paper's mean target is (0.9, 0.1, 0): the loss is
    beta * (|1 - 0.9| + |0 - 0.1| + |0 - 0|) = beta * 0.2, the median variant's the same here (two objects);
    d loss / d t_i = -beta * sign(t - target) / N per axis (sign(0) = 0), into the source pose's centre and
    (through R_s c_t) its rotation; nothing when detached."""
    T = torch.eye(4, dtype=DT).expand(1, 4, 4).clone()
    T[0, 0, 3] = 1.0
    L_t = torch.eye(4, dtype=DT).repeat(1, 2, 1, 1)
    L_t[0, :, :3, 3] = torch.tensor([[2.0, 1.0, 10.0], [-3.0, 1.0, 15.0]], dtype=DT)
    L_s = L_t.clone()
    L_s[0, :, :3, 3] += torch.tensor([[1.2, 0.0, 0.1], [0.6, 0.2, -0.1]], dtype=DT)
    L_s.requires_grad_()
    static = torch.ones(1, 2, dtype=torch.bool)
    beta = 0.05
    loss = scale_loss(T, L_t, L_s, static, weight=beta, target="pose", reduce="mean", detach_objects=False)
    assert loss.item() == pytest.approx(beta * 0.2, rel=1e-12)
    (grad,) = torch.autograd.grad(loss, L_s)
    g = torch.tensor([-beta * 1.0 / 2, -beta * -1.0 / 2, 0.0], dtype=DT)  # t_x = 1 > 0.9, t_y = 0 < 0.1
    expected = torch.zeros(1, 2, 4, 4, dtype=DT)
    expected[0, :, :3, 3] = g  # t_i = c_s - R_s R_t^T c_t: d/dc_s = I ...
    expected[0, :, :3, :3] = -g[:, None] * L_t[0, :, None, :3, 3]  # ... and d/dR_s[a, b] = -c_t[b] (R_t = I)
    torch.testing.assert_close(grad, expected, rtol=0, atol=1e-15)
    detached = scale_loss(T, L_t, L_s, static, weight=beta, target="pose", reduce="mean")
    assert not detached.requires_grad  # the default: the objects are constants
    # a third static object at (3, 0, 0): the mean moves to (1.6, 0.067, 0), the median to (1.2, 0, 0)
    L_t3 = torch.cat([L_t, L_t[:, :1]], 1)
    L_s3 = torch.cat([L_s.detach(), L_t[:, :1].clone()], 1)
    L_s3[0, 2, 0, 3] += 3.0
    static3 = torch.ones(1, 3, dtype=torch.bool)
    mean = scale_loss(T, L_t3, L_s3, static3, weight=1.0, target="pose", reduce="mean").item()
    median = scale_loss(T, L_t3, L_s3, static3, weight=1.0, target="pose", reduce="median").item()
    assert mean == pytest.approx(0.6 + 0.2 / 3 + 0.0, rel=1e-12)
    assert median == pytest.approx(0.2 + 0.0 + 0.0, rel=1e-12)
    with pytest.raises(ValueError, match="reduce must be one of"):
        scale_loss(T, L_t, L_s, static, reduce="trimmed")


def test_static_test_pe_weight_defaults_to_the_papers_alpha():
    assert StaticTestConfig().ssim_weight is None and StaticTestConfig().alpha == 0.85
    assert StaticTestConfig(ssim_weight=0.5).alpha == 0.5
