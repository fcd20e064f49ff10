"""`objdepth eval depth|odom|objects` end to end on small bags written with bag.writer.BagWriter."""

from __future__ import annotations

import json

import numpy as np
import pytest

from objdepth_ros.bag.writer import BagWriter
from objdepth_ros.cli import main
from objdepth_ros.records import Frame, ObjectBox, Prediction

H, W = 24, 64
K = np.array([[50.0, 0, 32], [0, 50.0, 12], [0, 0, 1]])
N = 6


def _pose(z: float) -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = z
    return T


def _car(track: int, moving: bool | None, score: float = 1.0, dz: float = 0.0) -> ObjectBox:
    return ObjectBox("Car", track, np.array([0.0, 1.0, 12.0 + dz]), np.array([4.0, 1.5, 1.6]), 0.0,
                     np.array([10.0, 2.0, 40.0, 22.0]), score=score, moving=moving)


def _gt_frame(i: int) -> Frame:
    depth = np.full((H, W), 10.0, np.float32)
    depth[: H // 3] = np.nan  # sky
    instances = np.zeros((H, W), np.uint16)
    instances[H // 2 :, 40:] = 5
    return Frame(stamp_ns=1_000_000_000 + i * 100_000_000, frame_id="camera", image=np.zeros((H, W, 3), np.uint8),
                 K=K, depth=depth, instances=instances, objects=[_car(5, True)], T_odom_camera=_pose(1.0 * i))


def _prediction(frame: Frame, scale: float = 1.0, moving_error: float = 1.0) -> Prediction:
    depth = np.full((H, W), 10.0 * scale, np.float32)
    depth[H // 2 :, 40:] *= moving_error  # the moving car's pixels
    return Prediction(stamp_ns=frame.stamp_ns, frame_id="camera", depth=depth, K=K,
                      objects=[_car(5, True, 0.9)], T_odom_camera=_pose(scale * (frame.T_odom_camera[2, 3])))


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    frames = [_gt_frame(i) for i in range(N)]
    gt = root / "drive_0001_sync"
    with BagWriter(gt) as bag:
        for f in frames:
            bag.write_frame(f)
    pred = root / "pred.mcap"
    with BagWriter(pred) as bag:
        for f in frames:
            bag.write_prediction(_prediction(f, scale=0.5, moving_error=1.5))
    short = root / "short.mcap"
    with BagWriter(short) as bag:
        for f in frames[:-2]:
            bag.write_prediction(_prediction(f))
    return root, gt, pred, short


def test_eval_depth_end_to_end(bags, capsys):
    root, gt, pred, _ = bags
    out = root / "depth.json"
    plots = root / "plots"
    assert main(["eval", "depth", "--pred", str(pred), "--gt", str(gt), "--json", str(out), "--no-crop",
                 "--plots", str(plots)]) == 0
    text = capsys.readouterr().out
    assert "Scaling ratios | med: 2.000" in text and "\\\\" in text
    r = json.loads(out.read_text())
    assert r["frames"] == N and r["crop"] is False
    # static pixels predicted at 5 m against 10 m (abs rel 0.5); moving ones at 7.5 m (abs rel 0.25)
    np.testing.assert_allclose(r["static"]["unscaled"]["abs_rel"], 0.5, rtol=1e-5)
    np.testing.assert_allclose(r["moving"]["unscaled"]["abs_rel"], 0.25, rtol=1e-5)
    np.testing.assert_allclose(r["median_ratio"]["median"], 2.0, rtol=1e-6)
    np.testing.assert_allclose(r["median_scaled"]["abs_rel"], r["moving"]["pixels"] / r["pixels"] * 0.5, rtol=1e-5)
    assert set(r) >= {"unscaled", "median_scaled", "median_ratio", "moving", "static", "by_distance", "frames"}
    assert (plots / "depth_by_distance.png").stat().st_size > 0


def test_eval_odom_end_to_end(bags, capsys):
    root, gt, pred, _ = bags
    out = root / "odom.json"
    assert main(["eval", "odom", "--pred", str(pred), "--gt", str(gt), "--json", str(out),
                 "--plots", str(root / "plots")]) == 0
    r = json.loads(out.read_text())
    np.testing.assert_allclose(r["scale_ratio"], 0.5)
    np.testing.assert_allclose(r["snippet_ate"]["mean"], 0.0, atol=1e-9)
    np.testing.assert_allclose(r["ate"], np.sqrt(np.mean((0.5 * np.arange(N)) ** 2)))
    assert r["frames"] == N and "drive_0001_sync" in r["sequences"]
    assert (root / "plots" / "trajectory_top_view.png").exists()


def test_eval_objects_end_to_end(bags, capsys):
    root, gt, pred, _ = bags
    out = root / "objects.json"
    assert main(["eval", "objects", "--pred", str(pred), "--gt", str(gt), "--json", str(out),
                 "--classes", "Car", "--plots", str(root / "plots")]) == 0
    r = json.loads(out.read_text())
    car = r["classes"]["Car"]
    assert car["num_gt"] == {"easy": 0, "moderate": 0, "hard": 0}  # 20 px high boxes: below every minimum
    assert car["bbox"]["AP40"]["moderate"] is None
    assert (root / "plots" / "pr_car.png").exists()


def test_split_selects_frames_by_bag_name_and_index(bags, tmp_path):
    root, gt, pred, _ = bags
    split = tmp_path / "split.txt"
    split.write_text("2011_01_01/drive_0001_sync 1 l\n2011_01_01/drive_0001_sync 3 l\n")
    out = tmp_path / "d.json"
    assert main(["eval", "depth", "--pred", str(pred), "--gt", str(gt), "--json", str(out), "--split", str(split)]) == 0
    assert json.loads(out.read_text())["frames"] == 2
    split.write_text("2011_01_01/drive_0002_sync 1 l\n")
    assert main(["eval", "depth", "--pred", str(pred), "--gt", str(gt), "--json", str(out), "--split", str(split)]) == 1


def test_mismatched_frame_sets_name_the_stamps(bags, capsys, tmp_path):
    root, gt, _, short = bags
    out = tmp_path / "x.json"
    for what in ("depth", "odom", "objects"):
        assert main(["eval", what, "--pred", str(short), "--gt", str(gt), "--json", str(out)]) == 1
        err = capsys.readouterr().err
        assert "2 ground-truth frames have no prediction" in err
        assert "1400000000, 1500000000" in err
    assert not out.exists()


def test_missing_topics_are_named(bags, capsys, tmp_path):
    root, gt, pred, _ = bags
    no_depth = tmp_path / "nodepth.mcap"
    with BagWriter(no_depth) as bag:
        for i in range(2):
            f = _gt_frame(i)
            f.depth = None
            bag.write_frame(f)
    assert main(["eval", "depth", "--pred", str(pred), "--gt", str(no_depth), "--json", str(tmp_path / "y.json")]) == 1
    assert "/gt/depth" in capsys.readouterr().err
    # a prediction bag given as ground truth: no image topic
    assert main(["eval", "odom", "--pred", str(pred), "--gt", str(pred), "--json", str(tmp_path / "y.json")]) == 1
    assert "/camera/image_raw" in capsys.readouterr().err


def test_eval_objects_reports_loose_iou_and_errors_by_distance(tmp_path, capsys):
    """Predictions 0.8 m beside the cars (BEV / 3D IoU 0.667): nothing at IoU 0.7, everything at 0.5."""
    size = (160, 96)

    def car(z: float, dx: float = 0.0, score: float = 1.0) -> ObjectBox:
        return ObjectBox("Car", 1, np.array([dx, 1.0, z]), np.array([4.0, 1.5, 1.6]), 0.0,
                         np.array([20.0, 20.0, 80.0, 70.0]), score=score)  # 50 px high: moderate

    frames = [Frame(stamp_ns=10**9 + i * 10**8, frame_id="camera", image=np.zeros((size[1], size[0], 3), np.uint8),
                    K=K, objects=[car(8.0 + 4 * i)]) for i in range(N)]
    gt, pred = tmp_path / "gt", tmp_path / "pred.mcap"
    with BagWriter(gt) as bag:
        for f in frames:
            bag.write_frame(f)
    with BagWriter(pred) as bag:
        for i, f in enumerate(frames):
            bag.write_prediction(Prediction(f.stamp_ns, "camera", np.ones((H, W), np.float32), K,
                                            objects=[car(8.0 + 4 * i, dx=0.8, score=0.9 - 0.1 * i)]))
    out = tmp_path / "objects.json"
    assert main(["eval", "objects", "--pred", str(pred), "--gt", str(gt), "--json", str(out), "--classes", "Car"]) == 0
    text = capsys.readouterr().out
    r = json.loads(out.read_text())
    strict, loose = r["classes"]["Car"], r["loose"]["classes"]["Car"]
    assert strict["num_gt"]["moderate"] == N and strict["bev"]["AP40"]["moderate"] == 0.0
    assert loose["min_overlap"] == {"bbox": 0.7, "bev": 0.5, "3d": 0.5} and "bbox" not in loose
    # 6 thresholds, precision 1 at positions 0-5 of 41: R40 counts 1-5 (5 / 40), R11 counts 0 and 4 (2 / 11)
    assert loose["bev"]["AP40"]["moderate"] == pytest.approx(100 * 5 / 40)
    assert loose["3d"]["AP11"]["moderate"] == pytest.approx(100 * 2 / 11)
    errors = r["errors"]["classes"]["Car"]
    assert errors["all"]["gt"] == N and errors["all"]["matched"] == N
    assert errors["all"]["center_error_bev_m"] == pytest.approx(0.8) and errors["all"]["depth_error_m"] == 0.0
    assert [b["gt"] for b in errors["by_distance"]] == [1, 2, 3, 0, 0, 0]  # z = 8, 12 ... 28 m
    assert errors["by_distance"][-1]["max"] is None  # the open last bin (inf) is null in JSON
    assert "Car errors of matched boxes (2D IoU >= 0.5)" in text and "LaTeX Car AP|R40 loose IoU 0.50" in text
    assert "60+" in text
