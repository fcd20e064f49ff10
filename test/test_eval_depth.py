"""Depth metrics on tiny hand-computed arrays, the Monodepth2 protocol details, and split lists."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from objdepth_ros.evaluation.depth import (
    DepthEvaluator,
    compute_errors,
    evaluation_mask,
    garg_crop,
    median_ratio,
    motion_masks,
    resize_depth,
)
from objdepth_ros.evaluation.report import depth_table
from objdepth_ros.kitti.splits import bag_drive_name, read_split, same_drive, split_key
from objdepth_ros.records import ObjectBox

EIGEN = Path(__file__).resolve().parents[1] / "config" / "kitti_splits" / "eigen" / "test_files.txt"


def test_each_metric_on_a_tiny_array():
    gt = np.array([2.0, 4.0, 10.0, 1.0])
    pred = np.array([1.0, 5.0, 10.0, 1.9])
    e = compute_errors(gt, pred)
    np.testing.assert_allclose(e["abs_rel"], (1 / 2 + 1 / 4 + 0 + 0.9 / 1) / 4)
    np.testing.assert_allclose(e["sq_rel"], (1 / 2 + 1 / 4 + 0 + 0.81 / 1) / 4)
    np.testing.assert_allclose(e["rmse"], np.sqrt((1 + 1 + 0 + 0.81) / 4))
    logs = [np.log(2.0), np.log(4 / 5), 0.0, np.log(1 / 1.9)]
    np.testing.assert_allclose(e["rmse_log"], np.sqrt(np.mean(np.square(logs))))
    # max(gt/pred, pred/gt) = 2, 1.25, 1, 1.9: strictly below 1.25, 1.5625, 1.953125
    assert (e["a1"], e["a2"], e["a3"]) == (0.25, 0.5, 0.75)


def test_median_scaling():
    gt = np.array([2.0, 4.0, 6.0])
    pred = np.array([1.0, 2.0, 3.5])
    assert median_ratio(gt, pred) == 2.0
    e = compute_errors(gt, pred * median_ratio(gt, pred))
    np.testing.assert_allclose(e["abs_rel"], (1 / 6) / 3)


def test_garg_crop_of_a_kitti_frame():
    assert garg_crop(375, 1242) == (153, 371, 44, 1197)
    mask = evaluation_mask(np.full((375, 1242), 10.0, np.float32))
    rows, cols = np.nonzero(mask)
    assert (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1) == (153, 371, 44, 1197)
    assert mask.sum() == (371 - 153) * (1197 - 44)
    assert evaluation_mask(np.full((375, 1242), 10.0, np.float32), crop=False).all()


def test_depth_range_and_nan_ground_truth():
    gt = np.array([[np.nan, 0.0005, 10.0, 85.0]], np.float32)
    np.testing.assert_array_equal(evaluation_mask(gt, crop=False), [[False, False, True, False]])


def test_prediction_is_resized_as_disparity():
    depth = np.array([[1.0, 2.0]], np.float32)
    out = resize_depth(depth, 1, 4)
    # disparity [1, 0.5] bilinearly to 4 columns (half-pixel centres): 1, 0.875, 0.625, 0.5
    np.testing.assert_allclose(out, [[1.0, 1 / 0.875, 1 / 0.625, 2.0]], rtol=1e-6)


def test_evaluator_unscaled_scaled_and_ratio_statistics():
    gt = np.full((8, 10), 10.0, np.float32)
    ev = DepthEvaluator(crop=False)
    ev.add(np.full((4, 5), 20.0, np.float32), gt)  # twice too far, at half resolution
    ev.add(np.full((8, 10), 10.0 / 3, np.float32), gt)  # three times too close
    out = ev.result()
    assert out["frames"] == 2 and out["pixels"] == 160
    # per-image abs rel 1 and 2/3, averaged over images
    np.testing.assert_allclose(out["unscaled"]["abs_rel"], (1 + 2 / 3) / 2, rtol=1e-6)
    np.testing.assert_allclose(out["unscaled"]["rmse"], (10 + 20 / 3) / 2, rtol=1e-6)
    assert out["unscaled"]["a3"] == 0.0
    np.testing.assert_allclose(out["median_scaled"]["abs_rel"], 0.0, atol=1e-6)
    assert out["median_scaled"]["a1"] == 1.0
    # ratios 0.5 and 3: median 1.75; std of ratios / median
    np.testing.assert_allclose(out["median_ratio"]["median"], 1.75)
    np.testing.assert_allclose(out["median_ratio"]["std"], np.std(np.array([0.5, 3.0]) / 1.75))
    assert out["moving"] is None and out["static"] is None


def test_images_weigh_equally_not_pixels():
    ev = DepthEvaluator(crop=False)
    gt_big = np.full((10, 10), 10.0, np.float32)
    ev.add(gt_big, gt_big)  # 100 exact pixels
    gt_small = np.full((10, 10), np.nan, np.float32)
    gt_small[0, 0] = 10.0
    pred = np.full((10, 10), 15.0, np.float32)
    ev.add(pred, gt_small)  # 1 pixel with abs rel 0.5
    np.testing.assert_allclose(ev.result()["unscaled"]["abs_rel"], 0.25, rtol=1e-6)


def test_prediction_is_clamped_to_the_depth_cap():
    gt = np.full((2, 2), 70.0, np.float32)
    ev = DepthEvaluator(crop=False)
    ev.add(np.full((2, 2), 100.0, np.float32), gt)
    np.testing.assert_allclose(ev.result()["unscaled"]["abs_rel"], 10 / 70, rtol=1e-6)


def test_moving_static_and_distance_bins():
    gt = np.full((4, 4), 5.0, np.float32)
    gt[2:] = 15.0  # lower half in the 10-20 m bin
    pred = gt.copy()
    instances = np.zeros((4, 4), np.uint16)
    instances[:, 3] = 7  # a moving car in the last column
    instances[0, 0] = 9  # an object of unknown motion
    pred[:, 3] *= 1.5
    objs = [ObjectBox("Car", 7, np.zeros(3), np.ones(3), 0.0, np.zeros(4), moving=True),
            ObjectBox("Car", 9, np.zeros(3), np.ones(3), 0.0, np.zeros(4), moving=None)]
    moving, static = motion_masks(instances, objs)
    assert moving.sum() == 4 and static.sum() == 11
    ev = DepthEvaluator(crop=False)
    ev.add(pred, gt, moving, static)
    out = ev.result()
    np.testing.assert_allclose(out["moving"]["unscaled"]["abs_rel"], 0.5, rtol=1e-6)
    assert out["moving"]["pixels"] == 4 and out["static"]["pixels"] == 11
    assert out["static"]["unscaled"]["abs_rel"] == pytest.approx(0.0, abs=1e-7)
    np.testing.assert_allclose(out["unscaled"]["abs_rel"], 4 * 0.5 / 16, rtol=1e-6)
    bins = {(b["min"], b["max"]): b for b in out["by_distance"]}
    assert bins[(0.0, 10.0)]["pixels"] == 8 and bins[(10.0, 20.0)]["pixels"] == 8
    np.testing.assert_allclose(bins[(0.0, 10.0)]["unscaled"]["rmse"], np.sqrt(2 * 2.5**2 / 8), rtol=1e-6)
    np.testing.assert_allclose(bins[(10.0, 20.0)]["unscaled"]["rmse"], np.sqrt(2 * 7.5**2 / 8), rtol=1e-6)
    assert bins[(20.0, 30.0)]["frames"] == 0 and bins[(20.0, 30.0)]["unscaled"]["abs_rel"] is None
    # median scaling takes one ratio per image from all valid pixels: median(gt) 10, median(pred)
    # (7.5 + 15) / 2, and applies it to every subset
    np.testing.assert_allclose(out["median_ratio"]["median"], 10 / 11.25, rtol=1e-6)
    scaled_moving = np.abs(gt[:, 3] - pred[:, 3] * 10 / 11.25) / gt[:, 3]
    np.testing.assert_allclose(out["moving"]["median_scaled"]["abs_rel"], scaled_moving.mean(), rtol=1e-6)


def test_invalid_predictions_are_counted_and_bad_shapes_rejected():
    gt = np.full((2, 2), 10.0, np.float32)
    pred = gt.copy()
    pred[0, 0] = np.nan
    ev = DepthEvaluator(crop=False)
    ev.add(pred, gt)
    assert ev.result()["invalid_prediction_pixels"] == 1
    with pytest.raises(ValueError, match="moving mask has shape"):
        ev.add(pred, gt, np.zeros((3, 3), bool), np.zeros((2, 2), bool))
    with pytest.raises(ValueError, match="no pixel of this frame"):
        ev.add(pred, np.full((2, 2), np.nan, np.float32))
    with pytest.raises(ValueError, match="no frame was evaluated"):
        DepthEvaluator().result()


def test_split_lists_and_frame_identity(tmp_path):
    entries = read_split(EIGEN)
    assert len(entries) == 697
    assert (entries[0].drive, entries[0].frame, entries[0].side) == ("2011_09_26_drive_0002_sync", 69, "l")
    assert bag_drive_name("/bags/2011_09_26_drive_0002_sync.mcap") == "2011_09_26_drive_0002_sync"
    assert bag_drive_name("/bags/2011_09_26_drive_0002_sync/") == "2011_09_26_drive_0002_sync"
    assert split_key("d", "r") == "d_image_03" and split_key("d", "l") == "d"
    assert same_drive("9", "09") and not same_drive("9", "10")
    bad = tmp_path / "bad.txt"
    bad.write_text("2011_09_26/2011_09_26_drive_0002_sync 69 l\n2011_09_26_drive_0002_sync x l\n")
    with pytest.raises(ValueError, match="bad.txt:2"):
        read_split(bad)
    with pytest.raises(FileNotFoundError, match="cannot read split file"):
        read_split(tmp_path / "missing.txt")
    empty = tmp_path / "empty.txt"
    empty.write_text("\n")
    assert read_split(empty) == []


def test_spread_flags_a_constant_prediction_next_to_the_ground_truths():
    """A collapsed network (one depth everywhere) scores plausible median-scaled numbers; the spread shows it."""
    rows = np.linspace(5.0, 50.0, 8, dtype=np.float32)[:, None]
    gt = np.repeat(rows, 10, 1)
    constant, good = DepthEvaluator(crop=False), DepthEvaluator(crop=False)
    constant.add(np.full((8, 10), 5.0, np.float32), gt)
    good.add(gt * 1.1, gt)
    c, g = constant.result()["spread"], good.result()["spread"]
    np.testing.assert_allclose(c["gt_log_std"], np.log(gt).std(), rtol=1e-6)
    assert c["pred_log_std"] < 1e-12 and c["constant"]
    np.testing.assert_allclose(g["pred_log_std"], g["gt_log_std"], rtol=1e-5)
    assert not g["constant"]
    assert "CONSTANT PREDICTION" in depth_table(constant.result())
    assert "CONSTANT PREDICTION" not in depth_table(good.result())
