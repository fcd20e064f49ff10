"""`objects.box_loss_mean`: the box losses averaged over foreground anchors (M3D-RPN) or over labelled objects,
against hand-computed values on outputs built from exact labels."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_model_anchors import K_IMAGE, fitted_objectnet, make_car

from objdepth_ros.model.anchors import label_targets
from objdepth_ros.model.objects import ObjectNet, ObjectOutputs
from objdepth_ros.model.objects_loss import DZ, objects_loss

# a near car (many foreground anchors) and a far one (few)
CARS = [
    make_car(np.array([-2.0, 1.2, 6.0]), (4.2, 1.5, 1.8), 2.5, track_id=1),
    make_car(np.array([3.0, 1.2, 15.0]), (4.2, 1.5, 1.8), 2.5, track_id=2),
]


def net_with(mean: str) -> ObjectNet:
    return fitted_objectnet(box_loss_mean=mean)


def test_the_object_mean_weighs_each_car_alike_and_the_anchor_mean_each_anchor():
    """Exact 2D boxes and 3D targets except dz, off by delta_i on every foreground anchor of car i: the 3D loss
    per anchor of car i is smooth L1 = delta_i^2 / 2. Averaged over anchors, the near car's many anchors set it;
    averaged over objects, it is the mean of the two cars' losses. The 2D loss is 0 either way (exact boxes)."""
    deltas = [0.4, 0.8]
    parts = {}
    for mean in ("anchor", "object"):
        net = net_with(mean)
        lab = label_targets(CARS, K_IMAGE, (256, 128), (128, 64), net.classes)
        anchors, priors = net.anchors.grid(4, 8)
        cls, match = net.anchors.assign(anchors, lab)
        fg = cls > 0
        targets = net.anchors.standardise(net.anchors.encode(anchors, priors, lab, match))
        L = anchors.shape[0]
        box3d = torch.zeros(1, L, 7, dtype=torch.float64)
        box3d[0, fg] = targets[:, 4:]
        box3d[0, fg, DZ] += torch.tensor(deltas, dtype=torch.float64)[match[fg]]
        box3d.requires_grad_(True)
        box2d = torch.zeros(1, L, 4, dtype=torch.float64)
        box2d[0, fg] = targets[:, :4]
        loss, parts[mean] = objects_loss(net, ObjectOutputs(torch.zeros(1, L, 3, dtype=torch.float64), box2d, box3d,
                                                            (4, 8), (128, 64)), [lab])
        counts = torch.bincount(match[fg], minlength=2).tolist()
        if mean == "object":
            loss.backward()
            # each anchor of car i: d loss / d dz = delta_i / (2 * count_i)
            grad = box3d.grad[0, fg, DZ]
            want = torch.tensor([deltas[i] / (2 * counts[i]) for i in match[fg].tolist()], dtype=torch.float64)
            torch.testing.assert_close(grad, want)
    assert counts[0] >= 3 * counts[1] >= 3  # the near car has at least three times the anchors
    per_car = [d * d / 2 for d in deltas]
    by_anchor = (counts[0] * per_car[0] + counts[1] * per_car[1]) / sum(counts)
    assert parts["anchor"]["box3d"] == pytest.approx(by_anchor, rel=1e-6)
    assert parts["object"]["box3d"] == pytest.approx(sum(per_car) / 2, rel=1e-6)
    assert parts["anchor"]["box2d"] == pytest.approx(0.0, abs=1e-6) and parts["object"]["box2d"] == pytest.approx(
        0.0, abs=1e-6)
    with pytest.raises(ValueError, match="objects.box_loss_mean must be one of"):
        net_with("label")
