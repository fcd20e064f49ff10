"""Backbones load torchvision-format ImageNet files; keys and shapes are those of torchvision's models."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from objdepth_ros.model.backbones import DenseNet, PretrainedLoadError, ResNet, load_pretrained


def _bn(prefix: str, c: int) -> dict[str, tuple[int, ...]]:
    keys = {f"{prefix}.{n}": (c,) for n in ("weight", "bias", "running_mean", "running_var")}
    keys[f"{prefix}.num_batches_tracked"] = ()
    return keys


def torchvision_resnet_keys(blocks: tuple[int, ...]) -> dict[str, tuple[int, ...]]:
    """Key -> shape of torchvision's resnet18/34 state dict, written out from the published architecture."""
    keys = {"conv1.weight": (64, 3, 7, 7), **_bn("bn1", 64)}
    in_ch = 64
    for li, (n, c) in enumerate(zip(blocks, (64, 128, 256, 512)), start=1):
        for bi in range(n):
            p = f"layer{li}.{bi}"
            keys[f"{p}.conv1.weight"] = (c, in_ch if bi == 0 else c, 3, 3)
            keys.update(_bn(f"{p}.bn1", c))
            keys[f"{p}.conv2.weight"] = (c, c, 3, 3)
            keys.update(_bn(f"{p}.bn2", c))
            if bi == 0 and li > 1:
                keys[f"{p}.downsample.0.weight"] = (c, in_ch, 1, 1)
                keys.update(_bn(f"{p}.downsample.1", c))
        in_ch = c
    keys["fc.weight"], keys["fc.bias"] = (1000, 512), (1000,)
    return keys


def torchvision_densenet121_keys(old_style: bool = False) -> dict[str, tuple[int, ...]]:
    """Key -> shape of torchvision's densenet121; `old_style` uses the 'norm.1' names of the original file."""
    keys = {"features.conv0.weight": (64, 3, 7, 7), **_bn("features.norm0", 64)}
    c = 64
    for b, n in enumerate((6, 12, 24, 16), start=1):
        for i in range(1, n + 1):
            p = f"features.denseblock{b}.denselayer{i}"
            sep = "." if old_style else ""
            layer = {**_bn(f"{p}.norm{sep}1", c), f"{p}.conv{sep}1.weight": (128, c, 1, 1)}
            layer.update({**_bn(f"{p}.norm{sep}2", 128), f"{p}.conv{sep}2.weight": (32, 128, 3, 3)})
            if old_style:  # the original file has no num_batches_tracked
                layer = {k: v for k, v in layer.items() if not k.endswith("num_batches_tracked")}
            keys.update(layer)
            c += 32
        if b < 4:
            keys.update(_bn(f"features.transition{b}.norm", c))
            keys[f"features.transition{b}.conv.weight"] = (c // 2, c, 1, 1)
            c //= 2
    keys.update(_bn("features.norm5", c))
    keys["classifier.weight"], keys["classifier.bias"] = (1000, 1024), (1000,)
    return keys


def _random_state(keys: dict[str, tuple[int, ...]], seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        k: torch.tensor(7, dtype=torch.long) if s == () else torch.randn(s, generator=g) for k, s in keys.items()
    }


@pytest.mark.parametrize("arch,blocks", [("resnet18", (2, 2, 2, 2)), ("resnet34", (3, 4, 6, 3))])
def test_resnet_keys_and_shapes_match_torchvision(arch, blocks, tmp_path):
    expected = torchvision_resnet_keys(blocks)
    net = ResNet(arch)
    own = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    assert own == {k: v for k, v in expected.items() if not k.startswith("fc.")}
    state = _random_state(expected)
    path = tmp_path / f"{arch}.pth"
    torch.save(state, path)
    report = load_pretrained(net, path)
    assert report.ok and report.ignored_head == ["fc.weight", "fc.bias"]
    for k, v in net.state_dict().items():
        assert torch.equal(v, state[k]), k


def test_multi_image_conv1_is_tiled_and_divided():
    state = _random_state(torchvision_resnet_keys((2, 2, 2, 2)))
    net = ResNet("resnet18", num_input_images=2)
    report = load_pretrained(net, state)
    assert report.tiled == ["conv1.weight"]
    w = net.conv1.weight.detach()
    assert w.shape == (64, 6, 7, 7)
    torch.testing.assert_close(w[:, :3], state["conv1.weight"] / 2)
    torch.testing.assert_close(w[:, 3:], state["conv1.weight"] / 2)
    # the summed response to one image repeated twice equals the ImageNet filter's response
    # (in float64: float32 sums of 147 products of random weights miss 1e-5 now and then)
    x = torch.rand(1, 3, 32, 32, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    ref = torch.nn.functional.conv2d(x, state["conv1.weight"].double(), stride=2, padding=3)
    torch.testing.assert_close(net.conv1.double()(torch.cat([x, x], 1)), ref, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("old_style", [False, True])
def test_densenet121_keys_and_shapes_match_torchvision(old_style, tmp_path):
    expected = torchvision_densenet121_keys()
    net = DenseNet()
    own = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    assert own == {k: v for k, v in expected.items() if not k.startswith("classifier.")}
    file_keys = torchvision_densenet121_keys(old_style)
    state = _random_state(file_keys)
    torch.save(state, tmp_path / "densenet121.pth")
    report = load_pretrained(net, tmp_path / "densenet121.pth")
    assert report.ok and sorted(report.ignored_head) == ["classifier.bias", "classifier.weight"]
    k_new, k_file = "features.denseblock3.denselayer7.norm2.weight", "features.denseblock3.denselayer7.norm2.weight"
    if old_style:
        k_file = "features.denseblock3.denselayer7.norm.2.weight"
    assert torch.equal(net.state_dict()[k_new], state[k_file])


def test_densenet_stride16_output_and_dilated_last_block():
    net = DenseNet(growth_rate=8, block_config=(2, 2, 2, 2), num_init_features=16).eval()
    assert isinstance(net.features.transition3.pool, torch.nn.Identity)
    assert isinstance(net.features.transition2.pool, torch.nn.AvgPool2d)
    for layer in net.features.denseblock4.values():
        assert layer.conv2.dilation == (2, 2) and layer.conv2.padding == (2, 2)
    assert net.features.denseblock3.denselayer1.conv2.dilation == (1, 1)
    out = net(torch.rand(2, 3, 64, 96))
    assert out.shape == (2, net.out_channels, 4, 6)
    assert net.out_channels == 32  # 16 + 2*8 = 32 -> 16, three times, then 16 + 2*8 = 32


def test_mismatched_file_names_every_bad_key(tmp_path):
    state = _random_state(torchvision_resnet_keys((2, 2, 2, 2)))
    del state["layer3.1.bn2.running_var"]
    state["layer9.0.conv1.weight"] = torch.zeros(3)
    state["layer2.0.conv1.weight"] = torch.zeros(128, 64, 5, 5)
    net = ResNet("resnet18")
    before = net.conv1.weight.detach().clone()
    with pytest.raises(PretrainedLoadError) as err:
        load_pretrained(net, state)
    msg = str(err.value)
    assert "missing keys (1): layer3.1.bn2.running_var" in msg
    assert "unexpected keys (1): layer9.0.conv1.weight" in msg
    assert "layer2.0.conv1.weight: file (128, 64, 5, 5) vs network (128, 64, 3, 3)" in msg
    assert torch.equal(net.conv1.weight, before)  # strict: nothing loaded
    report = load_pretrained(net, state, strict=False)
    assert not report.ok and "conv1.weight" in report.loaded
    assert torch.equal(net.conv1.weight.detach(), state["conv1.weight"])


def test_width_multiplier_file_mismatch_and_unreadable_file(tmp_path):
    with pytest.raises(PretrainedLoadError, match="shape mismatches"):
        load_pretrained(ResNet("resnet18", width=0.5), _random_state(torchvision_resnet_keys((2, 2, 2, 2))))
    bad = tmp_path / "broken.pth"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(PretrainedLoadError, match="broken.pth is not a readable torch weight file"):
        load_pretrained(ResNet("resnet18"), bad)
    with pytest.raises(FileNotFoundError, match="nothere.pth"):
        load_pretrained(ResNet("resnet18"), tmp_path / "nothere.pth")


def test_models_load_imagenet_files_into_all_three_encoders(tmp_path):
    from objdepth_ros.model.config import ModelConfig
    from objdepth_ros.model.networks import build_models

    cfg = ModelConfig.from_dict({"input_size": [128, 64], "objects": {"head_channels": 8, "bins": 2}})
    models = build_models(cfg)
    resnet = _random_state(torchvision_resnet_keys((2, 2, 2, 2)), seed=1)
    densenet = _random_state(torchvision_densenet121_keys(old_style=True), seed=2)
    torch.save(resnet, tmp_path / "resnet18-f37072fd.pth")
    torch.save(densenet, tmp_path / "densenet121-a639ec97.pth")
    reports = models.load_imagenet(tmp_path / "resnet18-f37072fd.pth", tmp_path / "densenet121-a639ec97.pth")
    assert all(r.ok for r in reports.values()) and reports["pose"].tiled == ["conv1.weight"]
    assert torch.equal(models.depth.encoder.layer4[1].bn2.running_var, resnet["layer4.1.bn2.running_var"])
    assert torch.equal(models.pose.encoder.layer1[0].conv1.weight, resnet["layer1.0.conv1.weight"])
    torch.testing.assert_close(models.pose.encoder.conv1.weight[:, 3:], resnet["conv1.weight"] / 2)
    own = models.objects.backbone.state_dict()["features.denseblock4.denselayer16.conv2.weight"]
    assert torch.equal(own, densenet["features.denseblock4.denselayer16.conv.2.weight"])


def test_imagenet_files_are_routed_by_their_keys_and_a_wrong_architecture_is_one_line(tmp_path):
    from objdepth_ros.model.config import ModelConfig
    from objdepth_ros.model.networks import build_models

    torch.save(_random_state(torchvision_resnet_keys((2, 2, 2, 2)), seed=1), tmp_path / "r18.pth")
    torch.save(_random_state(torchvision_densenet121_keys(), seed=2), tmp_path / "d121.pth")
    paper = build_models(ModelConfig.from_dict({"input_size": [128, 64], "objects": {"head_channels": 8, "bins": 2}}))
    reports = paper.load_imagenet_files([tmp_path / "d121.pth", tmp_path / "r18.pth"])  # any order
    assert sorted(reports) == ["depth", "objects", "pose"] and all(r.ok for r in reports.values())
    lite = build_models(ModelConfig.from_yaml(Path(__file__).parents[1] / "config" / "model_lite.yaml"))
    with pytest.raises(PretrainedLoadError) as err:
        lite.load_imagenet_files([tmp_path / "r18.pth"])
    msg = str(err.value)
    assert "\n" not in msg and "r18.pth do not fit ResNet" in msg and "shape mismatches (" in msg
    assert "conv1.weight: file (64, 3, 7, 7) vs network (32, 3, 7, 7)" in msg and "more)" in msg
    torch.save({"fc.weight": torch.zeros(2, 2)}, tmp_path / "other.pth")
    with pytest.raises(PretrainedLoadError, match="neither a torchvision ResNet nor a DenseNet"):
        paper.load_imagenet_files([tmp_path / "other.pth"])
