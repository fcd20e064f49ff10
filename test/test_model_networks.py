"""DepthNet, PoseNet, ObjectNet: shapes and ranges at several sizes, pose training, row-binned conv, loss."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_model_anchors import K_IMAGE, make_car, random_cars
from torch.nn import functional

from objdepth_ros.geometry.se3 import invert_transform
from objdepth_ros.model.anchors import label_targets
from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.depth import DepthNet, disp_to_depth
from objdepth_ros.model.networks import build_models
from objdepth_ros.model.objects import ObjectNet, RowBinnedConv2d
from objdepth_ros.model.objects_loss import objects_loss
from objdepth_ros.model.pose import PoseNet
from objdepth_ros.model.precision import inference, prepare_input, prepare_module


def tiny(**over) -> ModelConfig:
    cfg = {
        "input_size": [64, 32],
        "depth": {"width": 0.125, "decoder_channels": [4, 4, 8, 8, 16]},
        "pose": {"width": 0.125, "decoder_channels": 16},
        "objects": {
            "growth_rate": 4,
            "block_config": [1, 2, 2, 1],
            "num_init_features": 8,
            "head_channels": 16,
            "classes": ["Car"],
            "anchor_count": 4,
            "anchor_min_height": 0.1,
            "anchor_max_height": 0.8,
        },
    }
    for k, v in over.items():
        if isinstance(v, dict):
            cfg[k].update(v)
        else:
            cfg[k] = v
    return ModelConfig.from_dict(cfg)


@pytest.mark.parametrize("hw", [(64, 64), (64, 128), (96, 160)])
def test_depth_shapes_and_range(hw):
    torch.manual_seed(0)
    net = DepthNet(tiny(min_depth=0.5, max_depth=50.0)).eval()
    x = torch.rand(2, 3, *hw)
    with torch.no_grad():
        disps = net(x)
        depth = net.depth(x)
    assert [tuple(d.shape) for d in disps] == [(2, 1, hw[0] >> s, hw[1] >> s) for s in range(4)]
    assert all(((d > 0) & (d < 1)).all() for d in disps)
    assert depth.shape == (2, 1, *hw)
    assert depth.min() >= 0.5 and depth.max() <= 50.0


def test_disp_to_depth_spans_the_range():
    d = disp_to_depth(torch.tensor([0.0, 1.0, 0.5]), 0.1, 80.0)
    torch.testing.assert_close(d[:2], torch.tensor([80.0, 0.1]))
    torch.testing.assert_close(d[2], torch.tensor(1.0 / (0.5 * (10.0 - 1 / 80) + 1 / 80)))
    assert disp_to_depth(torch.tensor([0.5], dtype=torch.bfloat16)).dtype == torch.float32


def test_bad_input_sizes_are_explained():
    net = DepthNet(tiny())
    with pytest.raises(ValueError, match="multiples of 32, got 40x64"):
        net(torch.rand(1, 3, 40, 64))
    with pytest.raises(ValueError, match="at least 64"):
        net(torch.rand(1, 3, 32, 64))
    with pytest.raises(ValueError, match="differ in shape"):
        PoseNet(tiny())(torch.rand(1, 3, 32, 64), torch.rand(1, 3, 64, 64))
    with pytest.raises(ValueError, match=r"expects \(N, 3, H, W\)"):
        ObjectNet(tiny())(torch.rand(1, 6, 32, 64))


def test_pose_output_and_frame_order():
    torch.manual_seed(0)
    net = PoseNet(tiny()).eval()
    a, b = torch.rand(2, 3, 64, 96), torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        out = net(a, b)
        assert out.axis_angle.shape == (2, 3) and out.translation.shape == (2, 3) and out.T.shape == (2, 4, 4)
        torch.testing.assert_close(out.T[:, :3, 3], out.translation)
        R = out.T[:, :3, :3]
        torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3).expand(2, 3, 3), atol=1e-5, rtol=0)
        # target a, source b later: T_t->s = net(a, b); with b as target, a earlier: inverse of the same
        T_ab = net.target_to_source(a, b, source_is_later=True)
        T_ba = net.target_to_source(b, a, source_is_later=False)
        torch.testing.assert_close(T_ab, out.T)
        torch.testing.assert_close(T_ba, invert_transform(out.T))
        torch.testing.assert_close(T_ab @ T_ba, torch.eye(4).expand(2, 4, 4), atol=1e-6, rtol=0)


def test_pose_of_identical_frames_goes_to_identity_with_training():
    torch.manual_seed(0)
    net = PoseNet(tiny(pose={"forward_init": 0.0}))
    # the 0.01 output scale keeps the initial motion small but not zero
    held_out = torch.rand(2, 3, 32, 64)

    def error() -> float:
        net.eval()
        with torch.no_grad():
            T = net(held_out, held_out).T
        net.train()
        return float((T - torch.eye(4)).abs().max())

    before = error()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    for _ in range(50):
        x = torch.rand(2, 3, 32, 64)
        loss = (net(x, x).T - torch.eye(4)).square().sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = error()
    assert after < 1e-3 and after < before / 4, (before, after)


@pytest.mark.parametrize("bins,height", [(1, 5), (3, 6), (4, 7), (6, 6), (8, 5)])
def test_row_binned_conv_matches_per_band_convolutions(bins, height):
    torch.manual_seed(0)
    conv = RowBinnedConv2d(3, 4, 3, bins)
    with torch.no_grad():
        conv.weight.normal_()
        conv.bias.normal_()
    x = torch.randn(2, 3, height, 5)
    y = conv(x)
    xp = functional.pad(x, (1, 1, 1, 1))
    for i in range(height):
        band = min(bins - 1, int((i + 0.5) * bins / height))
        w = conv.weight[band].reshape(4, 3, 3, 3)
        ref = functional.conv2d(xp[:, :, i : i + 3], w, conv.bias[band])
        torch.testing.assert_close(y[:, :, i : i + 1], ref, rtol=1e-5, atol=1e-5)
    one = RowBinnedConv2d(3, 4, 1, 1)
    ref = functional.conv2d(x, one.weight[0].reshape(4, 3, 1, 1), one.bias[0])
    torch.testing.assert_close(one(x), ref, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("hw", [(32, 64), (64, 96)])
def test_objectnet_output_shapes(hw):
    net = ObjectNet(tiny()).eval()
    with torch.no_grad():
        out = net(torch.rand(2, 3, *hw))
    fh, fw = hw[0] // 16, hw[1] // 16
    L = fh * fw * 12
    assert out.cls_logits.shape == (2, L, 2) and out.box2d.shape == (2, L, 4) and out.box3d.shape == (2, L, 7)
    assert out.feature_size == (fh, fw) and out.input_size == (hw[1], hw[0])


def _object_batch(rng, n_images, net, image=(128, 64)):
    """Images with bright boxes where the cars are, and their labels."""
    K = K_IMAGE / 2
    K[2, 2] = 1
    images, labels = [], []
    for _ in range(n_images):
        cars = [c for c in random_cars(rng, 3) if c.box2d[2] - c.box2d[0] > 4]
        img = np.full((image[1], image[0], 3), 0.2, np.float32)
        for c in cars:
            x1, y1, x2, y2 = (int(round(v)) for v in c.box2d / 2)
            img[max(0, y1) : max(0, y2), max(0, x1) : max(0, x2)] = 0.9
        images.append(torch.from_numpy(img).permute(2, 0, 1))
        labels.append((cars, K_IMAGE, (256, 128)))
    return torch.stack(images), labels


def test_object_loss_decreases_and_decodes_gradients_into_the_head():
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    cfg = tiny(input_size=[128, 64])
    net = ObjectNet(cfg)
    images, samples = _object_batch(rng, 4, net)
    net.anchors.fit_anchors(samples * 3)
    labels = [label_targets(o, K, s, net.input_size, net.classes) for o, K, s in samples]
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(15):
        loss, parts = objects_loss(net, net(images), labels)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
        assert parts["foreground"] > 0 and all(np.isfinite(v) for v in parts.values())
    assert losses[-1] < 0.7 * losses[0], losses
    # decoded detections are differentiable in the head outputs
    net.eval()
    dets = net.decode(net(images[:1]), K_IMAGE, (256, 128), score_thresh=0.0, max_dets=5)[0]
    assert len(dets.objects) == 5
    (dets.center.sum() + dets.rotation_y.sum() + dets.size.sum()).backward()
    assert net.head.glob_out.weight.grad.abs().sum() > 0


def test_object_loss_without_foreground_is_classification_only():
    net = ObjectNet(tiny(input_size=[128, 64]))
    car = make_car(np.array([0.0, 1.0, 15.0]), (4.0, 1.5, 1.8), 0.0)
    net.anchors.fit_anchors([([car], K_IMAGE, (256, 128))])
    empty = label_targets([], K_IMAGE, (256, 128), net.input_size, net.classes)
    loss, parts = objects_loss(net, net(torch.rand(1, 3, 64, 128)), [empty])
    assert parts["foreground"] == 0 and parts["box2d"] == 0 and parts["box3d"] == 0
    assert loss.item() == pytest.approx(parts["cls"]) and loss.item() > 0


def test_build_models_and_precision_paths_agree():
    torch.manual_seed(0)
    models = build_models(tiny()).eval()
    x = torch.rand(1, 3, 64, 128)
    with inference("fp32"):
        ref = models.depth.depth(x)
        ref_pose = models.pose(x, x.flip(-1)).T
    prepare_module(models, channels_last=True)
    xc = prepare_input(x, True)
    assert xc.is_contiguous(memory_format=torch.channels_last)
    with inference("fp32"):
        torch.testing.assert_close(models.depth.depth(xc), ref, rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(models.pose(xc, prepare_input(x.flip(-1), True)).T, ref_pose, rtol=1e-4, atol=1e-5)
    with inference("bf16"):
        d16 = models.depth.depth(xc)
    assert d16.dtype == torch.float32
    rel = ((d16 - ref).abs() / ref).median()
    assert rel < 0.02, rel
    with pytest.raises(ValueError, match="precision must be one of"), inference("fp8"):
        pass


def test_nms_keeps_the_best_of_overlapping_boxes():
    from objdepth_ros.model.objects import nms

    boxes = torch.tensor([[0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30], [0, 0, 10, 9], [21, 20, 31, 30.0]])
    scores = torch.tensor([0.5, 0.9, 0.3, 0.8, 0.2])
    # box 1 (best) suppresses 0 (IoU 0.82) and 3 (IoU 0.74); 2 suppresses 4 (IoU 0.82)
    assert nms(boxes, scores, 0.5).tolist() == [1, 2]
    assert nms(boxes, scores, 0.8).tolist() == [1, 3, 2]  # IoU(1, 0) = 9/11 > 0.8 still suppresses 0
    assert nms(boxes, scores, 0.5, max_keep=1).tolist() == [1]
    assert nms(boxes[:0], scores[:0], 0.5).tolist() == []


@pytest.mark.parametrize("shape", [(2, 3, 5, 7), (1, 8, 2, 2)])
def test_reflection_padding_is_the_same_in_both_memory_formats(shape):
    from objdepth_ros.model.depth import reflection_pad1

    x = torch.randn(*shape)
    ref = torch.nn.ReflectionPad2d(1)(x)
    torch.testing.assert_close(reflection_pad1(x), ref, rtol=0, atol=0)
    xc = x.contiguous(memory_format=torch.channels_last)
    out = reflection_pad1(xc)
    assert out.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(out, ref, rtol=0, atol=0)


def test_bf16_stored_weights_give_the_autocast_results():
    import copy

    torch.manual_seed(0)
    models = build_models(tiny(input_size=[128, 64])).eval()
    car = make_car(np.array([0.0, 1.0, 15.0]), (4.0, 1.5, 1.8), 0.0)
    models.objects.anchors.fit_anchors([([car], K_IMAGE, (256, 128))])
    fast = prepare_module(copy.deepcopy(models), channels_last=True, bf16_weights=True)
    assert fast.depth.encoder.conv1.weight.dtype == torch.bfloat16
    assert fast.objects.head.loc_conv.weight.dtype == torch.bfloat16
    assert fast.depth.encoder.bn1.weight.dtype == torch.float32
    assert fast.objects.anchors.priors.dtype == torch.float64
    prepare_module(models, channels_last=True)
    x = prepare_input(torch.rand(2, 3, 64, 128), True)
    with inference("bf16"):
        torch.testing.assert_close(fast.depth.depth(x), models.depth.depth(x), rtol=0, atol=0)
        torch.testing.assert_close(fast.pose(x, x.flip(0)).T, models.pose(x, x.flip(0)).T, rtol=0, atol=0)
        a, b = fast.objects(x), models.objects(x)
        torch.testing.assert_close(a.box3d, b.box3d, rtol=0, atol=0)


def test_bf16_autocast_keeps_disparity_heads_and_pose_geometry_in_float32():
    """In bf16, sigmoid(z) rounds to exactly 1 (zero gradient) once z passes about 6, pinning a pixel at
    min_depth for good; the disparity heads therefore run in float32, where a logit of 8 still learns."""
    z = torch.tensor(8.0, dtype=torch.bfloat16, requires_grad=True)
    torch.sigmoid(z).backward()
    assert z.grad.item() == 0.0  # the failure the float32 head avoids
    torch.manual_seed(0)
    net = DepthNet(tiny())
    head = net.decoder.disp[0].conv
    with torch.no_grad():
        head.weight.zero_()
        head.bias.fill_(8.0)  # every full-resolution logit is 8
    with torch.autocast("cpu", dtype=torch.bfloat16):
        disp = net(torch.rand(1, 3, 64, 64))[0]
    assert disp.dtype == torch.float32 and 0.999 < disp.min() < 1.0
    disp.sum().backward()
    assert head.bias.grad.item() > 0  # sigmoid'(8) = 3.4e-4 per pixel, not 0
    pose = PoseNet(tiny())
    a, b = torch.rand(2, 3, 64, 96), torch.rand(2, 3, 64, 96)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        T = pose.target_to_source(a, b, source_is_later=False)
        out = pose(b, a)
    assert T.dtype == out.T.dtype == torch.float32
    torch.testing.assert_close(T @ out.T, torch.eye(4).expand(2, 4, 4), atol=1e-6, rtol=0)


def test_pose_rotation_and_translation_have_their_own_output_scales():
    torch.manual_seed(0)
    ref = PoseNet(tiny()).eval()
    scaled = PoseNet(tiny(pose={"rotation_scale": 0.01, "translation_scale": 0.5})).eval()
    scaled.load_state_dict(ref.state_dict())
    a, b = torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        r, s = ref(a, b), scaled(a, b)
    torch.testing.assert_close(s.axis_angle, r.axis_angle)  # rotation untouched
    torch.testing.assert_close(s.translation, 50 * r.translation)
    old = ModelConfig.from_dict({"pose": {"output_scale": 0.5}})  # checkpoints from before the split
    assert (old.pose.rotation_scale, old.pose.translation_scale) == (0.5, 0.5)


def test_forward_init_starts_moving_forward_by_a_fraction_of_the_initial_depth():
    """pose.forward_init 0.05: the first pose is 1/20 of DepthNet's initial depth straight ahead (T_later<-earlier
    moves a static point towards the camera: t_z < 0), at Monodepth2's scales and with the object scaling."""
    for over, start_depth in (({}, 1 / (0.5 * (10 - 0.01) + 0.01)),
                              ({"min_depth": 5.0, "max_depth": 5000.0, "pose": {"translation_scale": 0.5}}, None)):
        cfg = tiny(**over)
        d0 = float(disp_to_depth(torch.tensor(0.5), cfg.min_depth, cfg.max_depth))
        if start_depth is not None:
            assert d0 == pytest.approx(start_depth)
        net = PoseNet(cfg).eval()
        torch.nn.init.zeros_(net.decoder.out.weight)  # only the bias: the initial motion itself
        with torch.no_grad():
            out = net(torch.rand(2, 3, 32, 64), torch.rand(2, 3, 32, 64))
        torch.testing.assert_close(out.translation[:, 2], torch.full((2,), -0.05 * d0))
        assert out.translation[:, :2].abs().max() < 0.5 * 0.05 * d0  # sideways: the small random start of Monodepth2
    assert abs(PoseNet(tiny(pose={"forward_init": 0.0})).decoder.out.bias[5]) < 1  # Monodepth2: about zero
