"""Rotation post-optimisation (M3D-RPN's hill-climb): the projected cuboid's 2D box against the predicted
2D box, recovering the true rotation from a perturbed start, alone and through `ObjectNet.decode`."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_model_anchors import K_IMAGE, make_car, random_cars, tiny_config

from objdepth_ros.geometry.cuboid import box_corners, project_points
from objdepth_ros.geometry.iou import iou_2d
from objdepth_ros.model.anchors import label_targets
from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.objects import REFINE_MIN_STEP, ObjectNet, ObjectOutputs, cuboid_box_fit, refine_rotation

F64 = torch.float64
K = torch.tensor(K_IMAGE, dtype=F64)
# near and off the optical axis, where the 2D box pins the rotation down around the truth (far away and on the
# axis, other rotations fit the box as well or nearly: the search then ends in another optimum)
CARS = [([-6.0, 1.2, 15.0], [4.2, 1.5, 1.8], 2.5), ([4.0, 1.4, 14.0], [4.4, 1.45, 1.75], -3.0),
        ([-3.0, 1.0, 10.0], [4.2, 1.5, 1.8], -1.0)]


def tight_box(center, size, ry) -> torch.Tensor:
    uv = project_points(box_corners(center, size, ry), K)
    return torch.cat([uv.amin(1), uv.amax(1)], -1)


def car_tensors():
    center = torch.tensor([c for c, _, _ in CARS], dtype=F64)
    size = torch.tensor([s for _, s, _ in CARS], dtype=F64)
    ry = torch.tensor([r for _, _, r in CARS], dtype=F64)
    return center, size, ry


def test_fit_is_the_negative_l1_distance_of_the_clipped_box_edges():
    center, size, ry = car_tensors()
    box = tight_box(center, size, ry)
    fit, valid = cuboid_box_fit(center, size, ry, box, K, (1e4, 1e4))
    torch.testing.assert_close(fit, torch.zeros(3, dtype=F64), rtol=0, atol=1e-9)
    assert valid.all()
    shifted = box + torch.tensor([1.0, -2.0, 0.5, 0.0], dtype=F64)
    fit, _ = cuboid_box_fit(center, size, ry, shifted, K, (1e4, 1e4))
    torch.testing.assert_close(fit, torch.full((3,), -3.5, dtype=F64))
    # clipped to the 256x128 image: a predicted box reaching 50 px beyond the left edge counts from 0
    assert bool((box[:, 0] >= 0).all() and (box[:, 2] <= 256).all() and (box[:, 3] <= 128).all())
    wide = box.clone()
    wide[:, 0] = -50.0
    torch.testing.assert_close(cuboid_box_fit(center, size, ry, wide, K, (256, 128))[0], -box[:, 0])
    wide[:, 2] = 300.0  # and 44 px beyond the right edge of the image, 300 - x2 beyond the box otherwise
    torch.testing.assert_close(cuboid_box_fit(center, size, ry, wide, K, (256, 128))[0], -box[:, 0] - (256 - box[:, 2]))
    torch.testing.assert_close(cuboid_box_fit(center, size, ry, wide, K, (1e4, 1e4))[0], -box[:, 0] - (300 - box[:, 2]))
    behind = torch.tensor([[0.0, 1.0, 1.0]], dtype=F64)  # a 4.2 m car centred 1 m ahead: corners behind
    assert not bool(cuboid_box_fit(behind, size[:1], ry[:1], box[:1], K, (256, 128))[1])


@pytest.mark.parametrize("offset", [-0.3, -0.15, 0.2, 0.3])
def test_hill_climb_recovers_the_true_rotation_from_a_perturbed_start(offset):
    center, size, ry = car_tensors()
    box = tight_box(center, size, ry)
    start = ry + offset
    out = refine_rotation(center, size, start, box, K, (256, 128))
    err = (out - ry + math.pi) % (2 * math.pi) - math.pi
    assert err.abs().max() < REFINE_MIN_STEP, err
    assert bool((out >= -math.pi).all() and (out < math.pi).all())
    # a cuboid with a corner behind the camera keeps its rotation
    near = torch.tensor([[0.0, 1.0, 1.0]], dtype=F64)
    torch.testing.assert_close(refine_rotation(near, size[:1], start[:1], box[:1], K, (256, 128)), start[:1])


def _outputs_for(net: ObjectNet, cars, alpha_offset: float) -> ObjectOutputs:
    """Head outputs whose best anchors decode to `cars`, with every alpha off by `alpha_offset`."""
    fh, fw = 64 // 16, 128 // 16
    anchors, priors = net.anchors.grid(fh, fw)
    lab = label_targets(cars, K_IMAGE, (256, 128), (128, 64), net.classes)
    lab.values[:, 6] += alpha_offset
    best = iou_2d(anchors, lab.boxes).argmax(0)
    match = torch.full((anchors.shape[0],), -1, dtype=torch.long)
    match[best] = torch.arange(len(cars))
    targets = net.anchors.standardise(net.anchors.encode(anchors, priors, lab, match))
    L = anchors.shape[0]
    logits = torch.full((1, L, 3), -20.0, dtype=F64)
    logits[0, :, 0] = 20.0
    logits[0, best, 0], logits[0, best, 1] = -20.0, 20.0
    box2d, box3d = torch.zeros(1, L, 4, dtype=F64), torch.zeros(1, L, 7, dtype=F64)
    box2d[0, match >= 0], box3d[0, match >= 0] = targets[:, :4], targets[:, 4:]
    return ObjectOutputs(logits, box2d, box3d, (fh, fw), (128, 64))


def _net_and_cars(seed: int) -> tuple[ObjectNet, list]:
    """A small ObjectNet with anchors fitted to random cars, and the test cars CARS as labels."""
    rng = np.random.default_rng(seed)
    net = ObjectNet(tiny_config()).eval()
    net.anchors.fit_anchors([(random_cars(rng, 4), K_IMAGE, (256, 128)) for _ in range(30)])
    return net, [make_car(np.array(c), s, r, track_id=i) for i, (c, s, r) in enumerate(CARS)]


def test_decode_refines_rotation_when_configured_and_keeps_the_alpha_gradient():
    net, cars = _net_and_cars(3)
    outputs = _outputs_for(net, cars, alpha_offset=0.25)
    assert net.config.rotation_refine is True  # on by default (measured to help: docs/models.md)

    def by_car(dets):
        return [min(dets.objects, key=lambda d: np.linalg.norm(d.center - c.center)) for c in cars]

    plain = by_car(net.decode(outputs, K_IMAGE, (256, 128), score_thresh=0.5, nms_iou=0.99, rotation_refine=False)[0])
    np.testing.assert_allclose([d.rotation_y for d in plain], [c.rotation_y + 0.25 for c in cars], atol=1e-9)
    outputs.box3d.requires_grad_(True)
    dets = net.decode(outputs, K_IMAGE, (256, 128), score_thresh=0.5, nms_iou=0.99, rotation_refine=True)[0]
    for det, car in zip(by_car(dets), cars, strict=True):
        assert abs(det.rotation_y - car.rotation_y) < REFINE_MIN_STEP
        np.testing.assert_allclose(det.center, car.center, atol=1e-9)  # centre and size stay as predicted
        np.testing.assert_allclose(det.box2d, car.box2d, atol=1e-9)
    # alpha moves with rotation_y; both tensors still carry the gradient of the predicted alpha
    ray = torch.atan2(dets.center[:, 0], dets.center[:, 2])
    torch.testing.assert_close(torch.remainder(dets.rotation_y - dets.alpha - ray + math.pi, 2 * math.pi) - math.pi,
                               torch.zeros(3, dtype=F64), rtol=0, atol=1e-9)
    dets.alpha.sum().backward()
    assert outputs.box3d.grad is not None and outputs.box3d.grad[..., 6].abs().sum() > 0
    # the config key decides when decode is not told: objects.rotation_refine
    assert ModelConfig.from_dict({"objects": {"rotation_refine": False}}).objects.rotation_refine is False
    auto = by_car(net.decode(outputs, K_IMAGE, (256, 128), score_thresh=0.5, nms_iou=0.99)[0])
    np.testing.assert_allclose([d.rotation_y for d in auto], [d.rotation_y for d in by_car(dets)])


def test_a_batch_is_refined_as_each_image_alone_with_its_own_intrinsics():
    net, cars = _net_and_cars(4)
    one = _outputs_for(net, cars, alpha_offset=0.25)
    two = ObjectOutputs(*(torch.cat([t, t]) for t in (one.cls_logits, one.box2d, one.box3d)), one.feature_size,
                        one.input_size)
    K_other = np.array(K_IMAGE, dtype=np.float64)
    K_other[0, 0] *= 1.1  # the second image: another focal length and principal point
    K_other[:2, 2] += [6.0, -3.0]
    Ks = np.stack([K_IMAGE, K_other])
    batch = net.decode(two, Ks, (256, 128), score_thresh=0.5, nms_iou=0.99)
    for i in range(2):
        alone = net.decode(one, Ks[i], (256, 128), score_thresh=0.5, nms_iou=0.99)[0]
        torch.testing.assert_close(batch[i].rotation_y, alone.rotation_y, rtol=0, atol=1e-12)
        torch.testing.assert_close(batch[i].alpha, alone.alpha, rtol=0, atol=1e-12)
        torch.testing.assert_close(batch[i].center, alone.center, rtol=0, atol=1e-12)
    assert not torch.allclose(batch[0].rotation_y, batch[1].rotation_y)  # the intrinsics mattered
