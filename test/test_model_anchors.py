"""3D anchors: shapes, grid order, priors, assignment, and encode -> decode = identity through to ObjectBoxes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from objdepth_ros.geometry.cuboid import rotation_y
from objdepth_ros.geometry.iou import iou_2d
from objdepth_ros.model.anchors import (
    Anchors,
    LabelTargets,
    anchor_grid,
    anchor_shapes,
    compute_anchor_priors,
    decode_2d,
    decode_3d,
    encode_2d,
    encode_3d,
    label_targets,
)
from objdepth_ros.model.config import ModelConfig, ObjectsConfig
from objdepth_ros.model.objects import ObjectNet, ObjectOutputs
from objdepth_ros.records import ObjectBox

K_IMAGE = np.array([[200.0, 0.0, 128.0], [0.0, 200.0, 64.0], [0.0, 0.0, 1.0]])  # for a 256x128 image


def make_car(center, size, ry, K=K_IMAGE, track_id=0, cls="Car") -> ObjectBox:
    """A labelled cuboid whose 2D box is the tight box of its projected corners."""
    l, h, w = size
    x, y, z = np.meshgrid([-l / 2, l / 2], [-h / 2, h / 2], [-w / 2, w / 2], indexing="ij")
    corners = np.stack([x.ravel(), y.ravel(), z.ravel()], 1) @ rotation_y(ry).T + center
    p = corners @ K.T
    uv = p[:, :2] / p[:, 2:]
    box = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
    return ObjectBox(cls, track_id, np.asarray(center, float), np.asarray(size, float), float(ry), box)


def random_cars(rng: np.random.Generator, n: int) -> list[ObjectBox]:
    cars = []
    for i in range(n):
        z = rng.uniform(6, 40)
        c = np.array([rng.uniform(-0.3, 0.3) * z, rng.uniform(0.05, 0.2) * z, z])
        size = np.array([rng.uniform(3.5, 4.5), rng.uniform(1.4, 1.7), rng.uniform(1.6, 1.9)])
        cars.append(make_car(c, size, rng.uniform(-math.pi, math.pi), track_id=i))
    return cars


def tiny_config(**objects) -> ModelConfig:
    return ModelConfig.from_dict(
        {
            "input_size": [128, 64],
            "objects": {
                **objects,
                "growth_rate": 4,
                "block_config": [1, 1, 1, 1],
                "num_init_features": 8,
                "head_channels": 8,
                "classes": ["Car", "Pedestrian"],
                "anchor_count": 4,
                "anchor_min_height": 0.1,
                "anchor_max_height": 0.8,
            },
        }
    )


def fitted_objectnet(**objects) -> ObjectNet:
    """A tiny ObjectNet (`tiny_config(**objects)`) in eval mode, its anchors fitted on 30 frames of random cars."""
    net = ObjectNet(tiny_config(**objects)).eval()
    rng = np.random.default_rng(3)
    net.anchors.fit_anchors([(random_cars(rng, 4), K_IMAGE, (256, 128)) for _ in range(30)])
    return net


def test_anchor_shapes_are_geometric_heights_times_ratios():
    cfg = ObjectsConfig()  # M3D-RPN: 12 heights 32..384 px at height 512, ratios 0.5, 1, 1.5
    s = anchor_shapes(512, cfg)
    assert s.shape == (36, 2)
    heights = s[::3, 1]
    torch.testing.assert_close(heights[0], torch.tensor(32.0, dtype=torch.float64))
    torch.testing.assert_close(heights[-1], torch.tensor(384.0, dtype=torch.float64))
    torch.testing.assert_close(heights[1:] / heights[:-1], torch.full((11,), 12.0 ** (1 / 11), dtype=torch.float64))
    torch.testing.assert_close(s[:3, 0], torch.tensor([16.0, 32.0, 48.0], dtype=torch.float64))


def test_anchor_grid_order_is_row_column_shape():
    shapes = torch.tensor([[10.0, 20.0], [30.0, 40.0]], dtype=torch.float64)
    g = anchor_grid(shapes, 2, 3)
    assert g.shape == (2 * 3 * 2, 4)
    # row 1, column 2, shape 1 -> index (1 * 3 + 2) * 2 + 1 = 11, centre (40, 24)
    torch.testing.assert_close(g[11], torch.tensor([25.0, 4.0, 55.0, 44.0], dtype=torch.float64))
    torch.testing.assert_close(g[0], torch.tensor([3.0, -2.0, 13.0, 18.0], dtype=torch.float64))


def test_anchor_subgrid_places_small_shapes_at_offsets_and_shares_their_priors():
    """`objects.anchor_subgrid` 2: the shapes under 24 px (of a 192-px input) sit at the four quarter-cell
    centres, (+-4, +-4) px. A 12-px car centred there overlaps no cell-centred anchor by IoU 0.5 (the 12-px
    one 8 x 8 / (2 x 144 - 64) = 0.29; the best, 18.9 px, 0.354) and one sub-grid anchor exactly. The copies
    of a shape share its prior and its count."""
    f64 = torch.float64
    cfg = ObjectsConfig(classes=("Car",), anchor_subgrid=2, anchor_subgrid_below=0.125)
    fine = Anchors(cfg, (64, 192))
    heights = anchor_shapes(192, cfg)[:, 1]  # 12 ... 144 px, ratio 1.253: four heights under 24 px
    assert int((heights < 24).sum()) == 12
    assert fine.num_anchors == 12 * 4 + 24
    torch.testing.assert_close(fine.offsets[:4], torch.tensor([[-4.0, -4], [4, -4], [-4, 4], [4, 4]], dtype=f64))
    assert fine.shape_index[:9].tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 2] and fine.shape_index[-1] == 35
    assert (fine.offsets[48:] == 0).all()
    car = torch.tensor([[6.0, 6.0, 18.0, 18.0]], dtype=f64)  # 12 x 12 px, centre (12, 12)
    labels = LabelTargets(car, torch.tensor([1]), torch.zeros(1, 7, dtype=f64))
    plain = Anchors(ObjectsConfig(classes=("Car",)), (64, 192))
    iou_plain = iou_2d(plain.grid(12, 4)[0], car)[:, 0]
    torch.testing.assert_close(iou_plain[1], torch.tensor(64 / 224, dtype=f64))  # cell (0, 0), 12 px, ratio 1
    assert 0.35 < float(iou_plain.max()) < 0.36
    boxes, _ = fine.grid(12, 4)
    iou_fine = iou_2d(boxes, car)[:, 0]
    # cell (0, 0), shape 1 (height 12, ratio 1), its fourth place (+4, +4): anchor index 1 * 4 + 3
    assert int(iou_fine.argmax()) == 7
    torch.testing.assert_close(boxes[7], car[0])
    cls, match = fine.assign(boxes, labels)
    assert cls[7] == 1 and match[7] == 0
    # priors: a car of the 12 x 12 shape pools into shape 1, and all four of its places carry it
    k = np.array([[100.0, 0, 32], [0, 100, 96], [0, 0, 1]])
    ob = ObjectBox("Car", 0, np.array([0.0, 0.0, 20.0]), np.array([4.0, 1.5, 1.8]), 0.0,
                   np.array([10.0, 10.0, 22.0, 22.0]))
    priors, counts = fine.compute_priors([([ob], k, (64, 192))])
    assert counts.tolist()[4:8] == [1, 1, 1, 1] and counts.sum() == 4
    for i in range(4, 8):
        torch.testing.assert_close(priors[i], torch.tensor([20.0, 1.8, 1.5, 4.0, 0.0], dtype=f64))
    with pytest.raises(ValueError, match="anchor_subgrid must be >= 1"):
        tiny_config(anchor_subgrid=0)


def test_encode_decode_functions_are_inverse():
    g = torch.Generator().manual_seed(0)
    n = 50
    f64 = torch.float64
    anchors = torch.cat([torch.rand(n, 2, generator=g, dtype=f64) * 100, torch.zeros(n, 2, dtype=f64)], 1)
    anchors[:, 2:] = anchors[:, :2] + 5 + torch.rand(n, 2, generator=g, dtype=f64) * 50
    boxes = anchors + torch.randn(n, 4, generator=g, dtype=torch.float64) * 2
    boxes[:, 2:] = torch.maximum(boxes[:, 2:], boxes[:, :2] + 1)
    torch.testing.assert_close(decode_2d(encode_2d(boxes, anchors), anchors), boxes, rtol=0, atol=1e-10)
    priors = torch.rand(n, 5, generator=g, dtype=f64) + torch.tensor([10.0, 1, 1, 3, -1.0], dtype=f64)
    values = torch.rand(n, 7, generator=g, dtype=torch.float64) * torch.tensor([200.0, 100, 50, 2, 2, 5, 6]) + 0.1
    values[:, 6] -= 3.1  # alpha in [-pi, pi), as labels give it
    back = decode_3d(encode_3d(values, anchors, priors), anchors, priors)
    torch.testing.assert_close(back, values, rtol=0, atol=1e-10)
    # hand-computed: a box twice the anchor's size, shifted by half its width
    a = torch.tensor([[0.0, 0.0, 10.0, 20.0]], dtype=torch.float64)
    b = torch.tensor([[0.0, -10.0, 20.0, 30.0]], dtype=torch.float64)
    torch.testing.assert_close(encode_2d(b, a), torch.tensor([[0.5, 0.0, math.log(2), math.log(2)]], dtype=f64))


def test_label_targets_scale_boxes_and_project_centres():
    car = make_car(np.array([2.0, 1.0, 20.0]), (4.0, 1.5, 1.8), 0.3)
    tram = make_car(np.array([0.0, 1.0, 10.0]), (1, 1.7, 0.6), 0, cls="Tram")
    lab = label_targets([car, tram], K_IMAGE, (256, 128), (128, 64), ["Car"])
    assert lab.classes.tolist() == [1, 0]
    beside = make_car(np.array([0.0, 1.0, 3.0]), (4.0, 1.5, 1.8), 0.0)
    beside.center = np.array([2.0, 1.0, 0.2])  # its centre is beside the camera, part of it in view
    assert label_targets([beside], K_IMAGE, (256, 128), (128, 64), ["Car"]).classes.tolist() == [0]
    torch.testing.assert_close(lab.boxes[0], torch.tensor(car.box2d / 2, dtype=torch.float64))
    u, v = (200 * 2 / 20 + 128) / 2, (200 * 1 / 20 + 64) / 2
    expected = [u, v, 20.0, 1.8, 1.5, 4.0, car.alpha]
    torch.testing.assert_close(lab.values[0], torch.tensor(expected, dtype=torch.float64))


def test_priors_are_means_of_matched_labels():
    cfg = tiny_config().objects
    anchors = Anchors(cfg, (128, 64))
    shapes = anchors.shapes  # heights 6.4 .. 51.2 px
    target = shapes[7]  # an anchor of height 25.6 px (index 2 * 3 + 1: ratio 1)

    def car_with_box(z, dims, alpha):
        box = np.array([40.0, 20.0, 40.0 + float(target[0]), 20.0 + float(target[1])])
        c = np.array([0.0, 0.0, z])  # on the optical axis: rotation_y = alpha
        return ObjectBox("Car", 0, c, np.array(dims), alpha, box * 2)  # given in the 256x128 image

    samples = [
        ([car_with_box(10.0, (4.0, 1.5, 1.8), 0.2)], K_IMAGE, (256, 128)),
        ([car_with_box(14.0, (3.0, 1.7, 1.6), -0.4)], K_IMAGE, (256, 128)),
    ]
    priors, counts = anchors.compute_priors(samples)
    assert counts[7] == 2 and counts.sum() == 2
    torch.testing.assert_close(priors[7], torch.tensor([12.0, 1.7, 1.6, 3.5, -0.1], dtype=torch.float64))
    # unused anchors copy the prior of the most similar used anchor (here the only one)
    torch.testing.assert_close(priors[0], priors[7])
    torch.testing.assert_close(compute_anchor_priors(samples, anchors), priors)
    with pytest.raises(ValueError, match="no label of classes"):
        anchors.compute_priors([([], K_IMAGE, (256, 128))])


def test_assignment_foreground_best_anchor_and_ignore():
    cfg = ObjectsConfig(classes=("Car",))
    anchors_mod = Anchors(cfg, (64, 64))
    anchors = torch.tensor(
        [[0, 0, 10, 10], [0, 0, 10, 14], [20, 20, 30, 30], [40, 40, 50, 50], [41, 41, 51, 51]], dtype=torch.float64
    )
    labels = LabelTargets(
        boxes=torch.tensor([[0, 0, 10, 12], [20, 20, 36, 30], [40, 40, 50, 50]], dtype=torch.float64),
        classes=torch.tensor([1, 1, 0]),
        values=torch.zeros(3, 7, dtype=torch.float64),
    )
    cls, match = anchors_mod.assign(anchors, labels)
    # anchor 0: IoU 100/120 = 0.83 >= 0.5 -> fg of label 0; anchor 1: 120/140 = 0.86 -> fg of label 0
    # anchor 2: IoU with label 1 = 100/160 = 0.625 -> fg; anchors 3, 4 overlap the unknown-class box -> ignored
    assert cls.tolist() == [1, 1, 1, -1, -1]
    assert match.tolist() == [0, 0, 1, -1, -1]
    # a label whose best anchor has IoU 0.4 (< fg_iou, >= best_iou) still gets that anchor
    f64 = torch.float64
    small = LabelTargets(torch.tensor([[20, 20, 30, 45]], dtype=f64), torch.tensor([1]), torch.zeros(1, 7, dtype=f64))
    cls, match = anchors_mod.assign(anchors, small)
    assert cls.tolist() == [0, 0, 1, 0, 0] and match.tolist() == [-1, -1, 0, -1, -1]



def test_assignment_ignore_band_and_best_anchor_floor():
    """`objects.bg_iou`: an anchor that is not foreground but overlaps a car by IoU in [bg_iou, fg_iou) is
    ignored rather than taught background; `best_iou` 0.2 gives a small car's best anchor (IoU 0.25) to it.
    Without the band (M3D-RPN) both are background."""
    f64 = torch.float64
    anchors = torch.tensor([[0, 0, 10, 10], [0, 0, 10, 4], [0, 0, 10, 2], [30, 30, 35, 35]], dtype=f64)
    labels = LabelTargets(torch.tensor([[0, 0, 10, 10], [30, 30, 40, 40]], dtype=f64), torch.tensor([1, 1]),
                          torch.zeros(2, 7, dtype=f64))
    # IoUs: anchor 0 with label 0: 1; anchor 1: 40 / 100 = 0.4; anchor 2: 0.2; anchor 3 with label 1: 25 / 100
    banded = Anchors(ObjectsConfig(classes=("Car",), bg_iou=0.3, best_iou=0.2), (64, 64))
    cls, match = banded.assign(anchors, labels)
    assert cls.tolist() == [1, -1, 0, 1] and match.tolist() == [0, -1, -1, 1]
    plain = Anchors(ObjectsConfig(classes=("Car",)), (64, 64))
    cls, match = plain.assign(anchors, labels)
    assert cls.tolist() == [1, 0, 0, 0] and match.tolist() == [0, -1, -1, -1]
    with pytest.raises(ValueError, match="bg_iou <= fg_iou"):
        tiny_config(bg_iou=0.6)
    with pytest.raises(ValueError, match="best_iou <= fg_iou"):
        tiny_config(best_iou=-0.1)

def test_log_depth_target_by_hand_and_inverse():
    """`objects.depth_encoding: log`: dz = log(z / z_a), the other targets unchanged, and decode inverts it."""
    f64 = torch.float64
    anchors = torch.tensor([[0.0, 0.0, 10.0, 20.0]], dtype=f64)
    priors = torch.tensor([[20.0, 1.6, 1.5, 3.9, 0.3]], dtype=f64)
    values = torch.tensor([[7.0, 12.0, 30.0, 1.8, 1.4, 4.2, -0.2]], dtype=f64)
    linear, log = encode_3d(values, anchors, priors), encode_3d(values, anchors, priors, log_depth=True)
    assert linear[0, 2].item() == pytest.approx(10.0) and log[0, 2].item() == pytest.approx(math.log(1.5))
    torch.testing.assert_close(torch.cat([log[:, :2], log[:, 3:]], 1), torch.cat([linear[:, :2], linear[:, 3:]], 1))
    torch.testing.assert_close(decode_3d(log, anchors, priors, log_depth=True), values, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="objects.depth_encoding"):
        tiny_config(depth_encoding="inverse")
    with pytest.raises(ValueError, match="depth_uncertainty needs objects.depth_encoding linear"):
        tiny_config(depth_encoding="log", depth_uncertainty=True)


@pytest.mark.parametrize("encoding, subgrid", [("linear", 1), ("log", 1), ("linear", 2)])
def test_encode_standardise_decode_gives_back_the_labelled_cuboids(encoding, subgrid):
    """Outputs built from the encoded, standardised labels decode to exactly the labelled ObjectBoxes, with
    either depth target, and with the small anchors on a sub-grid (every shape of the tiny config is small)."""
    rng = np.random.default_rng(3)
    net = ObjectNet(tiny_config(depth_encoding=encoding, anchor_subgrid=subgrid, anchor_subgrid_below=1.0)).eval()
    assert net.anchors.num_anchors == 12 * subgrid**2
    train = [(random_cars(rng, 4), K_IMAGE, (256, 128)) for _ in range(30)]
    info = net.anchors.fit_anchors(train)
    assert info["foreground_anchors"] > 0 and bool(net.anchors.fitted)
    assert (net.anchors.target_std >= 1e-2).all()
    # three well separated cars of the image (256 x 128); the network input is 128 x 64
    cars = [
        make_car(np.array([-6.0, 1.2, 15.0]), (4.2, 1.5, 1.8), 2.5, track_id=1),
        make_car(np.array([0.5, 1.0, 25.0]), (3.9, 1.6, 1.7), -0.7, track_id=2),
        make_car(np.array([4.0, 1.4, 14.0]), (4.4, 1.45, 1.75), -3.0, track_id=3),
    ]
    outputs, _ = label_outputs(net, cars)
    dets = net.decode(outputs, K_IMAGE, (256, 128), score_thresh=0.5, nms_iou=0.99)[0]
    assert len(dets.objects) == 3
    found = set()
    for det in dets.objects:
        gt = min(cars, key=lambda c: np.linalg.norm(c.center - det.center))
        found.add(gt.track_id)
        np.testing.assert_allclose(det.center, gt.center, atol=1e-9)
        np.testing.assert_allclose(det.size, gt.size, atol=1e-9)
        np.testing.assert_allclose(det.rotation_y, gt.rotation_y, atol=1e-9)
        np.testing.assert_allclose(det.box2d, gt.box2d, atol=1e-9)
        assert det.class_name == "Car" and det.score > 0.99
    assert found == {1, 2, 3}
    assert all(c.box2d[0] >= 0 and c.box2d[2] <= 256 for c in cars)  # inside the image: no clipping
    # the returned tensors are the same numbers
    np.testing.assert_allclose(dets.center.numpy(), np.stack([o.center for o in dets.objects]))


def label_outputs(net: ObjectNet, cars: list[ObjectBox], extra_columns: int = 0) -> tuple[ObjectOutputs, torch.Tensor]:
    """ObjectNet outputs for one 256x128 image (network input 128x64) whose best anchor per car regresses that
    car exactly, as a Car of probability ~1, and whose other anchors are background; box3d has
    7 + `extra_columns` columns (the extra ones 0). Returns (outputs, the best anchor of each car)."""
    fh, fw = 64 // 16, 128 // 16
    anchors, priors = net.anchors.grid(fh, fw)
    lab = label_targets(cars, K_IMAGE, (256, 128), (128, 64), net.classes)
    best = iou_2d(anchors, lab.boxes).argmax(0)  # one anchor per car
    assert len(set(best.tolist())) == len(cars)
    match = torch.full((anchors.shape[0],), -1, dtype=torch.long)
    match[best] = torch.arange(len(cars))
    targets = net.anchors.standardise(net.anchors.encode(anchors, priors, lab, match))
    L = anchors.shape[0]
    logits = torch.full((1, L, 3), -20.0, dtype=torch.float64)
    logits[0, :, 0] = 20.0
    logits[0, best, 0], logits[0, best, 1] = -20.0, 20.0
    box2d = torch.zeros(1, L, 4, dtype=torch.float64)
    box3d = torch.zeros(1, L, 7 + extra_columns, dtype=torch.float64)
    box2d[0, match >= 0], box3d[0, match >= 0, :7] = targets[:, :4], targets[:, 4:]
    return ObjectOutputs(logits, box2d, box3d, (fh, fw), (128, 64)), best


def test_decode_needs_fitted_anchors():
    net = ObjectNet(tiny_config())
    out = net(torch.rand(1, 3, 64, 128))
    with pytest.raises(RuntimeError, match="fit_anchors"):
        net.decode(out, K_IMAGE / 2)


def test_alpha_targets_wrap_and_decode_back_exactly_near_pi():
    """KITTI's cars seen from behind have alpha near +-pi: the target is the short way round."""
    f64 = torch.float64
    anchors = torch.tensor([[10.0, 10.0, 30.0, 40.0]], dtype=f64).repeat(4, 1)
    priors = torch.tensor([[20.0, 1.6, 1.5, 4.0, 3.0]], dtype=f64).repeat(4, 1)  # prior alpha 3.0 rad
    alphas = torch.tensor([-3.0, -3.14159, 3.14159, 2.9], dtype=f64)
    values = torch.tensor([[20.0, 25.0, 22.0, 1.6, 1.5, 4.0, 0.0]], dtype=f64).repeat(4, 1)
    values[:, 6] = alphas
    t = encode_3d(values, anchors, priors)
    # hand-computed: -3.0 - 3.0 = -6.0 wraps to 2 pi - 6.0 = 0.2832; 3.14159 - 3.0 = 0.14159; ...
    expected = torch.tensor([2 * math.pi - 6.0, 2 * math.pi - 6.14159, 0.14159, -0.1], dtype=f64)
    torch.testing.assert_close(t[:, 6], expected, rtol=0, atol=1e-12)
    assert bool((t[:, 6].abs() <= math.pi).all())
    back = decode_3d(t, anchors, priors)
    torch.testing.assert_close(back, values, rtol=0, atol=1e-12)
    assert bool((back[:, 6] >= -math.pi).all() and (back[:, 6] < math.pi).all())
    # a prediction past the wrap point decodes into [-pi, pi): 3.0 + 0.3 -> 3.3 - 2 pi
    past = t[:1].clone()
    past[0, 6] = 0.3
    wrapped = decode_3d(past, anchors[:1], priors[:1])[0, 6]
    torch.testing.assert_close(wrapped, torch.tensor(3.3 - 2 * math.pi, dtype=f64))


def test_alpha_prior_is_the_circular_mean_near_pi_not_zero():
    cfg = tiny_config().objects
    anchors = Anchors(cfg, (128, 64))
    target = anchors.shapes[7]

    def car(alpha):
        box = np.array([40.0, 20.0, 40.0 + float(target[0]), 20.0 + float(target[1])]) * 2
        return ObjectBox("Car", 0, np.array([0.0, 0.0, 12.0]), np.array([4.0, 1.5, 1.8]), alpha, box)

    samples = [([car(3.0)], K_IMAGE, (256, 128)), ([car(-3.1)], K_IMAGE, (256, 128))]
    priors, counts = anchors.compute_priors(samples)
    assert counts[7] == 2
    # the two headings are 0.1 + (2 pi - 6.283...) apart across pi: their mean is pi - 0.05, not (3.0 - 3.1) / 2
    np.testing.assert_allclose(float(priors[7, 4]), math.pi - 0.05, rtol=0, atol=1e-12)
    # three alphas around +-pi: the mean stays at +-pi (the linear mean would be -pi / 3)
    samples = [([car(a)], K_IMAGE, (256, 128)) for a in (math.pi - 0.2, -math.pi + 0.2, -math.pi)]
    mean = float(anchors.compute_priors(samples)[0][7, 4])
    assert abs(abs(mean) - math.pi) < 1e-12


def test_ignore_rule_turns_labels_into_ignore_regions():
    """A flagged label is class 0: anchors on it (IoU >= fg_iou) are neither foreground nor background,
    unless they are foreground of another label; its 3D values leave the priors untouched."""
    cfg = ObjectsConfig(classes=("Car",))
    anchors_mod = Anchors(cfg, (64, 64))

    def car(track, box):  # boxes given in a 128x128 image, the network input is 64x64
        return ObjectBox("Car", track, np.array([0.0, 0.0, 10.0]), np.array([4.0, 1.5, 1.8]), 0.0, np.array(box))

    cars = [car(1, [0, 0, 20, 24.0]), car(2, [2, 0, 22, 24.0]), car(3, [40, 40, 60, 60.0])]
    K = np.array([[50.0, 0, 64], [0, 50.0, 64], [0, 0, 1]])
    calls = []

    def hidden(objects, image_size):
        calls.append(image_size)
        return np.array([o.track_id != 1 for o in objects])

    lab = label_targets(cars, K, (128, 128), (64, 64), ["Car"], hidden)
    assert lab.classes.tolist() == [1, 0, 0] and calls == [(128, 128)]
    assert label_targets(cars, K, (128, 128), (64, 64), ["Car"]).classes.tolist() == [1, 1, 1]
    anchors = torch.tensor([[0, 0, 10, 12], [20, 20, 30, 30], [50, 50, 60, 60]], dtype=torch.float64)
    cls, match = anchors_mod.assign(anchors, lab)
    # anchor 0: IoU 1 with car 1 and 108 / 132 = 0.82 with hidden car 2 -> foreground of car 1;
    # anchor 1: IoU 1 with hidden car 3 -> ignored; anchor 2 overlaps nothing -> background
    assert cls.tolist() == [1, -1, 0] and match.tolist() == [0, -1, -1]
    only_hidden = [(cars[2:], K, (128, 128))]
    with pytest.raises(ValueError, match="no label of classes"):
        anchors_mod.compute_priors(only_hidden, hidden)
    assert anchors_mod.compute_priors(only_hidden)[1].sum() == 1
