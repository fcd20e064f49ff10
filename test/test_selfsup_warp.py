"""Object-aware view synthesis: exact integer-shift scenes, per-pixel reference, padding, gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from objdepth_ros.geometry.cuboid import object_pose
from objdepth_ros.geometry.se3 import invert_transform, make_transform, transform_from_parameters
from objdepth_ros.selfsup.losses import PhotometricConfig, photometric_loss
from objdepth_ros.selfsup.warp import slot_map_from_instances, synthesize_view

DT = torch.float64


def _K(H: int, W: int, f: float = 10.0, B: int = 1) -> torch.Tensor:
    return torch.tensor([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], dtype=DT).expand(B, 3, 3)


def _translation(x: float) -> torch.Tensor:
    return make_transform(torch.eye(3, dtype=DT), torch.tensor([x, 0.0, 0.0], dtype=DT))


def test_slot_map_from_instances():
    inst = torch.tensor([[[0, 5, 5], [7, 0, 9]]])
    ids = torch.tensor([[7, 5, 9]])
    np.testing.assert_array_equal(slot_map_from_instances(inst, ids)[0].numpy(), [[0, 2, 2], [1, 0, 3]])
    valid = torch.tensor([[True, True, False]])
    np.testing.assert_array_equal(slot_map_from_instances(inst, ids, valid)[0].numpy(), [[0, 2, 2], [1, 0, 0]])
    with pytest.raises(ValueError, match="disjoint"):
        slot_map_from_instances(inst, torch.tensor([[5, 5, 9]]))


def test_composite_uses_object_shift_on_object_pixels():
    """Background at 10 m with the camera 1 m right: 1 px; object at 5 m whose pose change is 2 m: 4 px."""
    H, W = 6, 16
    torch.manual_seed(0)
    source = torch.rand(1, 3, H, W, dtype=DT)
    depth = torch.full((1, 1, H, W), 10.0, dtype=DT)
    slot = torch.zeros(1, H, W, dtype=torch.long)
    slot[0, 1:4, 3:7] = 1
    depth[0, 0, 1:4, 3:7] = 5.0
    T = _translation(1.0)[None]
    L_t = object_pose(torch.tensor([[[0.0, 0.0, 5.0]]], dtype=DT), torch.tensor([[0.4]], dtype=DT))
    L_s = _translation(2.0) @ L_t  # the object's pose change L_s L_t^-1 is a 2 m shift to the right
    res = synthesize_view(source, depth, _K(H, W), T, L_t, L_s, torch.tensor([[True]]), slot)
    shift = torch.ones(H, W, dtype=torch.long)
    shift[1:4, 3:7] = 4
    u = torch.arange(W).expand(H, W) + shift
    inside = u <= W - 1
    expected = torch.gather(source[0], 2, u.clamp(max=W - 1).expand(3, H, W))
    np.testing.assert_allclose(res.image[0][:, inside].numpy(), expected[:, inside].numpy(), atol=1e-12)
    np.testing.assert_array_equal(res.valid[0, 0].numpy(), inside.numpy())
    # The same object flagged invalid (not associated) falls back to the camera motion.
    res = synthesize_view(source, depth, _K(H, W), T, L_t, L_s, torch.tensor([[False]]), slot)
    cam = synthesize_view(source, depth, _K(H, W), T)
    np.testing.assert_allclose(res.image.numpy(), cam.image.numpy(), atol=1e-15)


def test_object_warp_matches_per_pixel_reference():
    """Random rotating objects: every pixel against K L_s L_t^-1 D K^-1 p written out point by point."""
    H, W = 5, 7
    g = torch.Generator().manual_seed(2)
    depth = 4 + torch.rand(1, 1, H, W, generator=g, dtype=DT)
    slot = torch.randint(0, 3, (1, H, W), generator=g)
    K = _K(H, W, 6.0)
    T = transform_from_parameters(0.05 * torch.randn(1, 3, generator=g, dtype=DT), 0.3 * torch.randn(1, 3, generator=g,
                                                                                                       dtype=DT))
    L_t = object_pose(torch.randn(1, 2, 3, generator=g, dtype=DT) + torch.tensor([0, 0, 5.0], dtype=DT),
                      torch.randn(1, 2, generator=g, dtype=DT))
    L_s = object_pose(L_t[..., :3, 3] + 0.3 * torch.randn(1, 2, 3, generator=g, dtype=DT),
                      torch.randn(1, 2, generator=g, dtype=DT))
    source = torch.rand(1, 3, H, W, generator=g, dtype=DT)
    res = synthesize_view(source, depth, K, T, L_t, L_s, torch.ones(1, 2, dtype=torch.bool), slot)
    Kn = K[0].numpy()
    for v in range(H):
        for u in range(W):
            k = int(slot[0, v, u])
            M = T[0] if k == 0 else L_s[0, k - 1] @ invert_transform(L_t[0, k - 1])
            P = depth[0, 0, v, u].item() * np.linalg.inv(Kn) @ [u, v, 1.0]
            q = Kn @ (M[:3, :3].numpy() @ P + M[:3, 3].numpy())
            np.testing.assert_allclose(res.uv[0, :, v * W + u].numpy(), q[:2] / q[2], rtol=1e-12)


def test_padded_batch_equals_separate_samples():
    H, W = 5, 8
    g = torch.Generator().manual_seed(3)
    source = torch.rand(2, 3, H, W, generator=g, dtype=DT)
    depth = 3 + torch.rand(2, 1, H, W, generator=g, dtype=DT)
    T = torch.stack([_translation(0.2), _translation(-0.1)])
    L_t = object_pose(torch.tensor([[[0, 0, 4.0], [1, 0, 5.0]], [[0.5, 0, 4.0], [9, 9, 9.0]]], dtype=DT),
                      torch.zeros(2, 2, dtype=DT))
    L_s = _translation(0.3) @ L_t
    valid = torch.tensor([[True, True], [True, False]])  # sample 1 has one object and one padding slot
    slot = torch.randint(0, 3, (2, H, W), generator=g)
    slot[1][slot[1] == 2] = 0
    res = synthesize_view(source, depth, _K(H, W, B=2), T, L_t, L_s, valid, slot)
    for b, n in ((0, 2), (1, 1)):
        one = synthesize_view(source[b : b + 1], depth[b : b + 1], _K(H, W), T[b : b + 1], L_t[b : b + 1, :n],
                              L_s[b : b + 1, :n], valid[b : b + 1, :n], slot[b : b + 1])
        np.testing.assert_allclose(res.image[b].numpy(), one.image[0].numpy(), atol=1e-15)


def test_gradients_reach_depth_pose_and_objects():
    """torch.autograd.gradcheck of the full loss in float64 on a tiny case: depth, T and (centre, ry)."""
    H, W = 6, 8
    g = torch.Generator().manual_seed(4)
    image = torch.rand(1, 3, H, W, generator=g, dtype=DT)
    image = torch.nn.functional.avg_pool2d(torch.nn.functional.pad(image, (1, 1, 1, 1), mode="replicate"), 3, 1)
    sources = torch.stack([image.flip(-1), image.flip(-2)], 1)
    slot = torch.zeros(1, H, W, dtype=torch.long)
    slot[0, 2:5, 2:6] = 1
    K = _K(H, W, 8.0)
    cfg = PhotometricConfig(identity_noise=0.0)

    def loss(depth, axisangle, translation, center_t, ry_t, center_s, ry_s):
        T = transform_from_parameters(axisangle, translation)  # (1, 2, 4, 4): one per source
        L_t = object_pose(center_t, ry_t)
        L_s = object_pose(center_s, ry_s)
        return photometric_loss(image, sources, [depth], K, T, L_t, L_s, torch.ones(1, 2, 1, dtype=torch.bool), slot,
                                cfg).total

    inputs = (
        (3 + torch.rand(1, 1, H, W, generator=g, dtype=DT)).requires_grad_(),
        (0.02 * torch.randn(1, 2, 3, generator=g, dtype=DT)).requires_grad_(),
        (0.2 * torch.randn(1, 2, 3, generator=g, dtype=DT)).requires_grad_(),
        torch.tensor([[[0.1, 0.0, 3.5]]], dtype=DT, requires_grad=True),
        torch.tensor([[0.3]], dtype=DT, requires_grad=True),
        torch.tensor([[[[0.25, 0.02, 3.4]], [[0.05, -0.03, 3.7]]]], dtype=DT, requires_grad=True),
        torch.tensor([[[0.35], [0.28]]], dtype=DT, requires_grad=True),
    )
    assert torch.autograd.gradcheck(loss, inputs, eps=1e-6, atol=1e-6)
    grads = torch.autograd.grad(loss(*inputs), inputs)
    for name, grad in zip(("depth", "axisangle", "translation", "center_t", "ry_t", "center_s", "ry_s"), grads):
        assert grad.abs().sum() > 1e-6, f"no gradient reaches {name}"
