"""Report output: LaTeX rows in Monodepth2's format, JSON with NaN as null written atomically, tables."""

from __future__ import annotations

import json

import numpy as np

from objdepth_ros.evaluation.depth import DepthEvaluator
from objdepth_ros.evaluation.detection import Boxes, evaluate_detection
from objdepth_ros.evaluation.odometry import evaluate_odometry
from objdepth_ros.evaluation.report import (
    depth_table,
    detection_table,
    latex_row,
    odometry_table,
    top_view,
    write_json,
)


def test_latex_row_is_monodepth2s_format():
    assert latex_row([0.115, 0.903, 4.863]) == "&   0.115  &   0.903  &   4.863  \\\\"
    assert latex_row([None]) == "&       -  \\\\"


def test_write_json_nan_to_null_and_numpy_values(tmp_path):
    path = tmp_path / "sub" / "r.json"
    write_json(path, {"a": float("nan"), "b": np.float32(1.5), "c": np.arange(3), "d": {"e": np.int64(4)}})
    assert json.loads(path.read_text()) == {"a": None, "b": 1.5, "c": [0, 1, 2], "d": {"e": 4}}
    assert [p.name for p in path.parent.iterdir()] == ["r.json"]  # no temporary file left behind


def test_tables_show_the_numbers():
    ev = DepthEvaluator(crop=False)
    gt = np.full((4, 4), 10.0, np.float32)
    ev.add(gt * 2, gt)
    text = depth_table(ev.result())
    assert "Scaling ratios | med: 0.500 | std: 0.000" in text
    assert "&   1.000  &  10.000  &  10.000" in text  # unscaled abs rel, sq rel, rmse

    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[:, 2, 3] = np.arange(4)
    text = odometry_table(evaluate_odometry([(poses, poses)], ["seq"]))
    assert "Trajectory error (5-frame snippets, scale aligned): 0.0000" in text and "seq" in text

    box = Boxes.from_kitti(["Car"], [[0, 0, 100, 80]], dimensions=[[4, 1.5, 1.6]], location=[[0, 1, 20]],
                           score=[0.9])
    text = detection_table(evaluate_detection([box], [box], classes=["Car"]).to_json())
    assert "Car" in text and "9.09" in text and "LaTeX Car AP|R40" in text


def test_top_view_is_in_the_first_camera_frame():
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[:, :3, 3] = [[5.0, 0, 5.0], [6.0, 0, 8.0]]
    np.testing.assert_allclose(top_view(poses), [[0, 0], [1.0, 3.0]])
