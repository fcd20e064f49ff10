"""ObjectNet's depth uncertainty (`objects.depth_uncertainty`): the Laplace loss on dz, against hand-computed
values, and the decoded score p(class) * exp(-b metres), on outputs built from exact labels."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_model_anchors import K_IMAGE, fitted_objectnet, label_outputs, make_car

from objdepth_ros.model.anchors import label_targets
from objdepth_ros.model.objects import ObjectNet, ObjectOutputs
from objdepth_ros.model.objects_loss import DZ, objects_loss


def uncertain_net(on: bool = True) -> ObjectNet:
    return fitted_objectnet(depth_uncertainty=on)


CARS = [
    make_car(np.array([-6.0, 1.2, 15.0]), (4.2, 1.5, 1.8), 2.5, track_id=1),
    make_car(np.array([0.5, 1.0, 25.0]), (3.9, 1.6, 1.7), -0.7, track_id=2),
    make_car(np.array([4.0, 1.4, 14.0]), (4.4, 1.45, 1.75), -3.0, track_id=3),
]


def exact_outputs(net: ObjectNet, class_prob: list[float], log_b: list[float]):
    """`label_outputs` of CARS with the given class probability and predicted log b per car."""
    outputs, best = label_outputs(net, CARS, extra_columns=1)
    p = torch.tensor(class_prob, dtype=torch.float64)
    outputs.cls_logits[0, best, 0], outputs.cls_logits[0, best, 1] = torch.log(1 - p), torch.log(p)
    outputs.box3d[0, best, 7] = torch.tensor(log_b, dtype=torch.float64)
    return outputs, best


def test_the_head_regresses_an_eighth_value_only_with_the_key():
    x = torch.rand(1, 3, 64, 128)
    with torch.no_grad():
        assert uncertain_net(True)(x).box3d.shape[-1] == 8
        assert uncertain_net(False)(x).box3d.shape[-1] == 7


def test_the_score_is_the_class_probability_times_exp_minus_b_in_metres():
    net = uncertain_net()
    std_z = float(net.anchors.target_std[6])
    log_b = [math.log(0.2 / std_z), math.log(3.0 / std_z), math.log(0.5 / std_z)]  # b = 0.2, 3.0, 0.5 m
    outputs, _ = exact_outputs(net, [0.8, 0.99, 0.9], log_b)
    dets = net.decode(outputs, K_IMAGE, (256, 128), score_thresh=0.01, nms_iou=0.99)[0]
    assert len(dets.objects) == 3
    by_id = {}
    for det in dets.objects:
        gt = min(CARS, key=lambda c: np.linalg.norm(c.center - det.center))
        np.testing.assert_allclose(det.center, gt.center, atol=1e-9)  # the eighth value leaves the geometry
        np.testing.assert_allclose(det.size, gt.size, atol=1e-9)
        by_id[gt.track_id] = det.score
    assert by_id[1] == pytest.approx(0.8 * math.exp(-0.2), rel=1e-6)
    assert by_id[2] == pytest.approx(0.99 * math.exp(-3.0), rel=1e-6)
    assert by_id[3] == pytest.approx(0.9 * math.exp(-0.5), rel=1e-6)
    # best first: the sure car of lower class probability outranks the unsure one
    assert [o.score for o in dets.objects] == sorted(by_id.values(), reverse=True)
    # the threshold applies to the product: the unsure car (0.99 * 0.05) is not published at 0.3
    kept = net.decode(outputs, K_IMAGE, (256, 128), score_thresh=0.3, nms_iou=0.99)[0].objects
    assert len(kept) == 2 and all(o.score >= 0.3 for o in kept)


def test_the_depth_loss_is_the_laplace_likelihood_and_the_rest_smooth_l1():
    """Exact targets except dz off by delta on every foreground anchor, log b = c: the 3D loss per
    foreground anchor is |delta| exp(-c) + c, and without the key it is smooth L1 of delta."""
    net = uncertain_net()
    lab = label_targets(CARS, K_IMAGE, (256, 128), (128, 64), net.classes)
    anchors, priors = net.anchors.grid(4, 8)
    cls, match = net.anchors.assign(anchors, lab)
    fg = cls > 0
    assert int(fg.sum()) >= 2 and torch.equal(fg, match >= 0)
    targets = net.anchors.standardise(net.anchors.encode(anchors, priors, lab, match))
    L = anchors.shape[0]
    delta, c = 0.6, -0.4
    box3d = torch.zeros(1, L, 8, dtype=torch.float64)
    box3d[0, fg, :7] = targets[:, 4:]
    box3d[0, fg, DZ] += delta
    box3d[0, fg, 7] = c
    box3d.requires_grad_(True)
    box2d = torch.zeros(1, L, 4, dtype=torch.float64)
    box2d[0, fg] = targets[:, :4]
    logits = torch.zeros(1, L, 3, dtype=torch.float64)
    outputs = ObjectOutputs(logits, box2d, box3d, (4, 8), (128, 64))
    loss, parts = objects_loss(net, outputs, [lab])
    assert parts["box3d"] == pytest.approx(delta * math.exp(-c) + c, rel=1e-5)
    loss.backward()
    # d/d(dz) = exp(-c) / n_fg, d/d(log b) = (1 - |delta| exp(-c)) / n_fg, per foreground anchor
    n_fg = int(fg.sum())
    grad = box3d.grad[0, fg]
    torch.testing.assert_close(grad[:, DZ], torch.full((n_fg,), math.exp(-c) / n_fg, dtype=torch.float64))
    torch.testing.assert_close(grad[:, 7], torch.full((n_fg,), (1 - delta * math.exp(-c)) / n_fg, dtype=torch.float64))
    plain = uncertain_net(False)
    outputs7 = ObjectOutputs(logits, box2d, box3d.detach()[..., :7], (4, 8), (128, 64))
    _, parts7 = objects_loss(plain, outputs7, [lab])
    assert parts7["box3d"] == pytest.approx(0.5 * delta**2, rel=1e-5)  # smooth L1, beta 1
