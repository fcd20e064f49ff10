"""ONNX export (`objdepth export`) and the ONNX Runtime / OpenVINO / auto backends of runtime.Perception.

A lite model at 160x64 with anchors fitted on a synthetic drive (random weights): the exported networks must
give PyTorch's outputs on the drive's real frames to within what any x86 CPU kernel changes (1e-4).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from objdepth_ros.cli import main  # noqa: E402
from objdepth_ros.model.checkpoint import save_checkpoint  # noqa: E402
from objdepth_ros.model.config import ModelConfig  # noqa: E402
from objdepth_ros.model.networks import build_models  # noqa: E402
from objdepth_ros.runtime import backends  # noqa: E402
from objdepth_ros.runtime.backend_select import compare_with_torch  # noqa: E402
from objdepth_ros.runtime.backends import BackendError, OnnxEngine  # noqa: E402
from objdepth_ros.runtime.onnx_export import file_sha256, read_manifest, weights_sha256  # noqa: E402
from objdepth_ros.runtime.perception import Perception, PerceptionConfig, image_to_tensor  # noqa: E402
from objdepth_ros.synth.config import config_from_dict  # noqa: E402
from objdepth_ros.synth.world import generate_drive  # noqa: E402

LITE = dataclasses.replace(ModelConfig.from_yaml("config/model_lite.yaml"), input_size=(160, 64)).validate()
TOL = 1e-4


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # exports and backend choices stay in the test
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def drive():
    return list(generate_drive(config_from_dict({"frames": 5, "camera": {"width": 320, "height": 96}}), 3))


def lite_models(drive):
    """The lite networks, seeded, with anchors fitted on `drive` (eval mode)."""
    torch.manual_seed(0)
    m = build_models(LITE)
    m.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in drive])
    return m.eval()


@pytest.fixture(scope="module")
def models(drive):
    return lite_models(drive)


@pytest.fixture(scope="module")
def exported(models, tmp_path_factory):
    folder = tmp_path_factory.mktemp("export")
    ckpt = save_checkpoint(folder / "model.pt", models)
    assert main(["export", "--checkpoint", str(ckpt), "--out", str(folder / "onnx")]) == 0
    return ckpt, folder / "onnx"


def test_export_writes_files_and_manifest(exported, models):
    ckpt, out = exported
    m = read_manifest(out)
    assert sorted(p.name for p in out.iterdir()) == ["depth.onnx", "manifest.json", "objects.onnx", "pose.onnx"]
    assert m["input_size"] == [160, 64] and m["objects_input_size"] == [160, 64]
    assert m["checkpoint_sha256"] == file_sha256(ckpt) and m["weights_sha256"] == weights_sha256(models)
    assert m["min_depth"] == LITE.min_depth and m["max_depth"] == LITE.max_depth
    assert m["opset"] == 17 and m["torch_version"] == torch.__version__
    assert m["normalisation"]["depth"] == {"mean": 0.45, "std": 0.225}
    for entry in m["files"].values():
        assert file_sha256(out / entry["file"]) == entry["sha256"]


def differences(models, drive, backend: str, out) -> dict:
    engine = OnnxEngine(backend, out, read_manifest(out), threads=1)
    frames = [image_to_tensor(f.image, (160, 64), torch.device("cpu")) for f in drive]
    return compare_with_torch(models, engine, frames, frames[:2])


# OpenVINO beside torch once crashed a later training test (test_train_modes): a Core per network left the
# thread's alternate signal stack on unmapped memory, fixed by one Core per process (runtime.backends.openvino_core,
# test_runtime_online_backends). The comparison still runs in a child, so no third-party runtime fault can end
# the suite.
OPENVINO_CHILD = """
import json, sys
sys.path.insert(0, sys.argv[1])
import torch
import test_runtime_export as t
from objdepth_ros.model.checkpoint import load_checkpoint
models = load_checkpoint(sys.argv[2])[0].eval()
drive = list(t.generate_drive(t.config_from_dict({"frames": 5, "camera": {"width": 320, "height": 96}}), 3))
print(json.dumps(t.differences(models, drive, "openvino", sys.argv[3])))
"""


@pytest.mark.parametrize("backend", ["onnxruntime", "openvino"])
def test_exported_networks_match_pytorch_on_real_frames(exported, models, drive, backend):
    ckpt, out = exported
    if backend == "openvino":
        pytest.importorskip("openvino")
        child = subprocess.run([sys.executable, "-c", OPENVINO_CHILD, str(Path(__file__).parent), str(ckpt), str(out)],
                               capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
        assert child.returncode == 0, child.stderr[-2000:]
        d = json.loads(child.stdout.strip().splitlines()[-1])
    else:
        d = differences(models, drive, backend, out)
    assert d["disp"] <= TOL  # sigmoid disparity in (0, 1)
    assert d["pose"] <= TOL * d["pose_scale"] + 1e-7
    assert d["scores"] <= TOL
    assert d["boxes"] <= TOL * d["boxes_scale"]


def test_perception_on_onnxruntime_gives_torch_results(exported, models, drive):
    _, out = exported
    runs = {}
    for backend in ("torch", "onnxruntime"):
        p = Perception(copy.deepcopy(models), PerceptionConfig(backend=backend, precision="fp32", onnx_dir=str(out)))
        assert p.backend_choice.backend == backend
        runs[backend] = [p.process(f.stamp_ns, f.image, f.K, f.frame_id) for f in drive]
    for a, b in zip(runs["torch"], runs["onnxruntime"]):
        rel = np.abs(a.prediction.depth - b.prediction.depth) / a.prediction.depth
        assert rel.max() < TOL
        if a.T_t_to_s is not None:
            assert np.abs(a.T_t_to_s - b.T_t_to_s).max() < 1e-5
        assert len(a.prediction.objects) == len(b.prediction.objects) > 0
        assert max(abs(x.score - y.score) for x, y in zip(a.prediction.objects, b.prediction.objects)) < TOL


def test_an_objectnet_with_depth_uncertainty_exports_its_eighth_column_and_scores_alike(drive, tmp_path):
    """objects.depth_uncertainty: box3d has 8 columns through ONNX, and the published scores (class x
    exp(-b)) match torch's."""
    torch.manual_seed(0)
    config = dataclasses.replace(LITE, objects=dataclasses.replace(LITE.objects, depth_uncertainty=True))
    m = build_models(config.validate())
    m.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in drive])
    m.eval()
    ckpt = save_checkpoint(tmp_path / "model.pt", m)
    assert main(["export", "--checkpoint", str(ckpt), "--out", str(tmp_path / "onnx")]) == 0
    engine = OnnxEngine("onnxruntime", tmp_path / "onnx", read_manifest(tmp_path / "onnx"), threads=1)
    x = image_to_tensor(drive[0].image, (160, 64), torch.device("cpu"))
    with torch.no_grad():
        ref = m.objects(x).box3d.numpy()
    mine = engine.objects(x.numpy())[2]
    assert mine.shape == ref.shape == (1, ref.shape[1], 8)
    assert np.abs(mine - ref).max() <= TOL * max(1.0, np.abs(ref).max())
    runs = {}
    for backend in ("torch", "onnxruntime"):
        cfg = PerceptionConfig(backend=backend, precision="fp32", onnx_dir=str(tmp_path / "onnx"), score_threshold=0.0)
        p = Perception(copy.deepcopy(m), cfg)
        runs[backend] = [p.process(f.stamp_ns, f.image, f.K, f.frame_id).prediction.objects for f in drive[:2]]
    for a, b in zip(runs["torch"], runs["onnxruntime"]):
        assert len(a) == len(b) > 0
        assert max(abs(x.score - y.score) for x, y in zip(a, b)) < TOL


def test_files_of_other_weights_or_size_are_refused_with_the_fix(exported, models):
    _, out = exported
    other = copy.deepcopy(models)
    with torch.no_grad():
        other.depth.decoder.disp[0].conv.bias += 1.0
    with pytest.raises(BackendError, match="other weights.*objdepth export --checkpoint"):
        Perception(other, PerceptionConfig(backend="onnxruntime", onnx_dir=str(out)))
    with pytest.raises(BackendError, match="for input 160x64, not 192x64.*--size 192x64"):
        Perception(copy.deepcopy(models), PerceptionConfig(backend="onnxruntime", onnx_dir=str(out),
                                                           input_size=(192, 64)))


def test_a_swapped_file_is_refused(exported, tmp_path, models):
    import shutil

    _, out = exported
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    (bad / "pose.onnx").write_bytes((bad / "depth.onnx").read_bytes())
    with pytest.raises(BackendError, match="pose.onnx is not the file its manifest was written with"):
        Perception(copy.deepcopy(models), PerceptionConfig(backend="onnxruntime", onnx_dir=str(bad)))


def test_missing_runtime_names_the_install(models, monkeypatch):
    monkeypatch.setattr(backends, "available", lambda name: name == "torch")
    with pytest.raises(BackendError, match=r"backend openvino is not installed here: pip install openvino"):
        Perception(copy.deepcopy(models), PerceptionConfig(backend="openvino"))
    import objdepth_ros.runtime.backend_select as sel

    monkeypatch.setattr(sel, "available", lambda name: name == "torch")
    p = Perception(copy.deepcopy(models), PerceptionConfig(backend="auto"))
    assert p.backend_choice.backend == "torch" and "neither onnxruntime nor openvino" in p.backend_choice.reason


def test_auto_exports_measures_caches_and_logs(models, drive, tmp_path):
    said = []
    p = Perception(copy.deepcopy(models), PerceptionConfig(backend="auto", precision="fp32"), log=said.append)
    c = p.backend_choice
    assert c.backend in ("torch", "onnxruntime", "openvino") and c.reason.startswith("auto: measured on ")
    assert "torch fp32" in c.reason and "onnxruntime" in c.reason and any("exported" in s for s in said)
    cache = json.loads((tmp_path / "cache" / "objdepth_ros" / "backends.json").read_text())
    assert [v["backend"] for v in cache.values()] == [c.backend]
    again = Perception(copy.deepcopy(models), PerceptionConfig(backend="auto", precision="fp32"))
    assert again.backend_choice.backend == c.backend and "cached choice" in again.backend_choice.reason
    r = again.process(drive[0].stamp_ns, drive[0].image, drive[0].K, drive[0].frame_id)
    assert r.prediction.depth.shape == (64, 160)


def test_weight_swap_reexports_the_onnx_networks(models, drive):
    # the networks' own depth: the scale correction would fold two frames' estimates into one side only
    p = Perception(copy.deepcopy(models), PerceptionConfig(backend="onnxruntime", precision="fp32",
                                                           scale_correction=False))
    f = drive[0]
    before = p.process(f.stamp_ns, f.image, f.K, f.frame_id).prediction.depth
    new = copy.deepcopy(models)
    with torch.no_grad():
        new.depth.decoder.disp[0].conv.bias += 0.5
    p.load_weights({"depth": new.depth.state_dict()})
    assert p.swaps == 0 and len(p._swaps) == 1  # the re-export runs in the background; frames go on meanwhile
    p.finish_swaps()
    assert p.swaps == 1 and p.last_swap_s > 0
    p.reset()
    after = p.process(f.stamp_ns + 10**8, f.image, f.K, f.frame_id).prediction.depth
    ref = Perception(new, PerceptionConfig(precision="fp32", scale_correction=False)).process(
        f.stamp_ns, f.image, f.K, f.frame_id)
    assert (np.abs(after - before) / before).max() > 0.1  # the swap changed the ONNX outputs
    assert (np.abs(after - ref.prediction.depth) / ref.prediction.depth).max() < TOL


def test_swaps_faster_than_reexports_keep_only_the_newest_waiting(models, drive):
    p = Perception(copy.deepcopy(models), PerceptionConfig(backend="onnxruntime", precision="fp32",
                                                           scale_correction=False))
    f = drive[0]
    weights = []
    for bias in (0.2, 0.4, 0.6, 0.8):
        new = copy.deepcopy(models)
        with torch.no_grad():
            new.depth.decoder.disp[0].conv.bias += bias
        weights.append(new)
        p.load_weights({"depth": new.depth.state_dict()})
        assert len(p._swaps) <= 2  # the one exporting, and the newest waiting: older waiting ones are dropped
    p.finish_swaps()
    assert not p._swaps and 1 <= p.swaps <= 2
    got = p.process(f.stamp_ns, f.image, f.K, f.frame_id).prediction.depth
    ref = Perception(weights[-1], PerceptionConfig(precision="fp32", scale_correction=False)).process(
        f.stamp_ns, f.image, f.K, f.frame_id)
    assert (np.abs(got - ref.prediction.depth) / ref.prediction.depth).max() < TOL  # the last weights run


def test_export_command_refuses_bad_input(exported, tmp_path, capsys):
    ckpt, _ = exported
    with pytest.raises(SystemExit):
        main(["export", "--checkpoint", str(ckpt), "--out", str(tmp_path / "x"), "--size", "640by192"])
    assert main(["export", "--checkpoint", str(ckpt), "--out", str(tmp_path / "x"), "--size", "100x64"]) == 1
    assert "multiples of 32" in capsys.readouterr().err
    assert main(["export", "--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "y")]) == 1


def _bag(path, frames, seed):
    from test_train_helpers import write_drive

    return write_drive(path, frames, seed, size=(320, 96))


def test_int8_needs_16_calibration_frames(exported, tmp_path, capsys):
    pytest.importorskip("onnxruntime.quantization")
    ckpt, _ = exported
    small, held = _bag(tmp_path / "calib", 8, 11), _bag(tmp_path / "held", 3, 12)
    out = tmp_path / "q"
    assert main(["export", "--checkpoint", str(ckpt), "--out", str(out), "--no-check", "--int8", "--calib",
                 str(small), "--heldout", str(held)]) == 1
    err = capsys.readouterr().err
    assert "has 8 frames; int8 calibration needs at least 16" in err and "objdepth synth --frames 32" in err
    assert "int8" not in read_manifest(out) and not (out / "depth.int8.onnx").exists()
    assert main(["export", "--checkpoint", str(ckpt), "--out", str(out), "--int8"]) == 2


def test_int8_is_measured_kept_or_refused_and_runs(exported, models, drive, tmp_path, monkeypatch):
    pytest.importorskip("onnxruntime.quantization")
    import shutil

    from objdepth_ros.runtime import int8

    _, fp32 = exported
    folder = tmp_path / "q"
    shutil.copytree(fp32, folder)
    calib, held = _bag(tmp_path / "calib", 16, 11), _bag(tmp_path / "held", 3, 12)
    monkeypatch.setattr(int8, "MAX_ABS_REL_LOSS", -1.0)  # any cost at all is too much: refused
    with pytest.raises(int8.Int8Error, match=r"int8 worsens abs rel .* limit .*not kept"):
        int8.quantize_export(folder, calib, held)
    assert not (folder / "depth.int8.onnx").exists() and "int8" not in read_manifest(folder)
    with pytest.raises(BackendError, match="holds no accepted int8 models; objdepth export"):
        Perception(copy.deepcopy(models), PerceptionConfig(backend="onnxruntime", onnx_dir=str(folder), int8=True))
    report = int8.quantize_export(folder, calib, held, force=True)
    assert report["accepted"] and report["calibration_frames"] == 16 and report["heldout_frames"] == 3
    assert report["abs_rel_fp32"] > 0 and report["abs_rel_int8"] > 0 and report["pose_max_abs_diff"] >= 0
    assert set(read_manifest(folder)["int8"]["files"]) == {"depth", "pose"}
    p = Perception(copy.deepcopy(models), PerceptionConfig(backend="onnxruntime", onnx_dir=str(folder), int8=True))
    assert "int8" in p.backend_choice.reason
    ref = Perception(copy.deepcopy(models), PerceptionConfig(precision="fp32"))
    f = drive[0]
    d8, d32 = (q.process(f.stamp_ns, f.image, f.K, f.frame_id).prediction.depth for q in (p, ref))
    assert np.median(np.abs(d8 - d32) / d32) < 0.05  # int8, not equal, but the same depth map
    with pytest.raises(ValueError, match="int8 runs on the ONNX backends only"):
        PerceptionConfig(int8=True).validate()


def test_gpu_providers_only_where_this_onnxruntime_has_them(tmp_path):
    every = ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]
    assert backends.ort_providers("cpu", every, tmp_path) == ["CPUExecutionProvider"]
    got = backends.ort_providers("cuda", every, tmp_path)
    assert [p if isinstance(p, str) else p[0] for p in got] == every  # TensorRT first, the CPU last
    assert got[0][1] == {"trt_engine_cache_enable": True, "trt_engine_cache_path": str(tmp_path)}
    assert backends.ort_providers("cuda", every[1:], tmp_path) == every[1:]
    with pytest.raises(BackendError, match="onnxruntime on cuda needs onnxruntime-gpu"):
        backends.ort_providers("cuda", ["CPUExecutionProvider"], tmp_path)
    with pytest.raises(BackendError, match="openvino runs the exported networks on the CPU, not cuda"):
        OnnxEngine("openvino", tmp_path, {"files": {}}, 1, device="cuda")
