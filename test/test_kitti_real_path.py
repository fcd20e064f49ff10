"""The KITTI user's path on real frames: the committed fixture test/data/kitti_real (frames 10-12 of a
real 2011_09_26 drive at 1242x375, its velodyne scans and calibration; no OXTS, no timestamps) through
`objdepth kitti2mcap`, `train` (config/train_kitti.yaml with small networks: CI has a minute),
`infer` on the native frames, `eval depth` with the Garg crop, `viz` and the live node replaying the bag
at its 10 Hz with recording on.

What is checked is the geometry a real camera brings: K and the lidar depth of the real calibration, the
depth CameraInfo scaled with the resize (and the lidar edges landing on the image edges through it), the
Garg crop at KITTI's size, and a replay that gives what offline inference gives.
"""

from __future__ import annotations

import calendar
import json
import os
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml
from replay_support import replay_through_node
from rosbags.highlevel import AnyReader

from objdepth_ros.bag.readers import read_frames, read_predictions
from objdepth_ros.cli import main
from objdepth_ros.geometry.camera import scale_intrinsics
from objdepth_ros.kitti.calib import read_raw_calibration
from objdepth_ros.kitti.lidar import read_velodyne

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "test" / "data" / "kitti_real"
DAY = FIXTURE / "2011_09_26"
DRIVE = "2011_09_26_drive_sfnd_sync"
FRAMES = (10, 11, 12)
W, H = 1242, 375
NET = (640, 192)  # DepthNet input: the paper's size, with thin networks (CI has a minute; the paper's networks
# on these frames: docs/kitti.md "Real frames")
# lidar pixels per frame, counted on the *full* scans before the fixture's scans were cropped to the camera's
# view (experiments/real_kitti_fixture.py): the crop must not change the ground truth
DEPTH_PIXELS = (15331, 15425, 15585)
# Monodepth2's Garg crop at 1242x375: rows int(0.40810811 H)..int(0.99189189 H), cols int(0.03594771 W)..
GARG_1242x375 = (153, 371, 44, 1197)
DOMAIN = (os.getpid() + 11) % 200 + 20


def _run(args: list[str]) -> None:
    assert main(args) == 0, args


@pytest.fixture(scope="module")
def path(tmp_path_factory):
    """Every step of the path once; the tests check what each one wrote."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("kitti_real")
    bags = tmp / "bags"
    _run(["kitti2mcap", "--raw", str(FIXTURE), "--out", str(bags), "--no-progress"])
    bag = bags / DRIVE
    cfg = yaml.safe_load((REPO / "config" / "train_kitti.yaml").read_text())
    cfg["model"] = {"input_size": list(NET), "depth": {"width": 0.25, "decoder_channels": [4, 8, 16, 32, 64]},
                    "pose": {"width": 0.25, "decoder_channels": 32},
                    "objects": {"growth_rate": 8, "block_config": [2, 2, 2, 2], "num_init_features": 16,
                                "head_channels": 32}}
    cfg.pop("model_overrides", None)
    cfg["data"]["cache_dir"] = None
    cfg["optim"]["batch_size"] = 1
    cfg["run"].update(num_workers=0, threads=1, log_every=1, checkpoint_every=100, image_every=100, val_every=100)
    config = tmp / "train_kitti_ci.yaml"
    config.write_text(yaml.safe_dump(cfg))
    run = tmp / "run"
    _run(["train", "--config", str(config), "--data", str(bag), "--out", str(run), "--mode", "baseline",
          "--steps", "1", "--from-scratch", "--no-progress"])
    ckpt = run / "checkpoints" / "last.pt"
    pred = tmp / "pred"
    _run(["infer", "--checkpoint", str(ckpt), "--bag", str(bag), "--out", str(pred), "--no-objects"])
    depth_json = tmp / "depth.json"
    _run(["eval", "depth", "--pred", str(pred), "--gt", str(bag), "--json", str(depth_json)])
    _run(["viz", str(pred), "--gt", str(bag), "--out", str(tmp / "viz")])
    torch.set_num_threads(threads)
    yield {"tmp": tmp, "bag": bag, "ckpt": ckpt, "pred": pred, "depth_json": depth_json, "run": run}


def test_the_fixture_converts_with_the_real_calibration_and_lidar(path):
    frames = list(read_frames(path["bag"]))
    midnight = calendar.timegm((2011, 9, 26, 0, 0, 0)) * 1_000_000_000
    assert [f.stamp_ns - midnight for f in frames] == [i * 100_000_000 for i in FRAMES]  # nominal 10 Hz
    calib = read_raw_calibration(DAY)
    for f, count in zip(frames, DEPTH_PIXELS):
        assert f.image.shape == (H, W, 3) and f.T_odom_camera is None
        np.testing.assert_allclose(f.K, calib.P_rect[2][:, :3])  # camera 2's rectified K: 721.5377, (609.6, 172.9)
        assert np.isfinite(f.depth).sum() == count
        valid = f.depth[np.isfinite(f.depth)]
        assert valid.min() > 1.0 and valid.max() < 120.0  # metres of a street scene, camera z
        # the HDL-64E's beams (+2 to -24.8 deg) cover the image's lower 80 % to its bottom, the sky rows none
        rows = np.where(np.isfinite(f.depth).any(axis=1))[0]
        assert 50 < rows.min() < 120 and rows.max() >= H - 3


def lidar_edge_score(image: np.ndarray, points_cam: np.ndarray, K: np.ndarray) -> float:
    """How strongly the image has edges where the lidar has depth edges, when `points_cam` (N, 3) are
    projected with `K` into `image` (h, w, 3): mean Sobel magnitude at the midpoints of horizontally
    neighbouring lidar pixels (<= 6 px apart) whose depths differ by more than 30 %, over the image mean.
    The right K puts car and pole outlines on their image edges; a K off by a few pixels does not."""
    h, w = image.shape[:2]
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    edges = cv2.GaussianBlur(np.hypot(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1)),
                             (0, 0), 1.0)
    uvw = points_cam @ K.T
    u, v = np.round(uvw[:, 0] / uvw[:, 2]).astype(int), np.round(uvw[:, 1] / uvw[:, 2]).astype(int)
    keep = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    sparse = np.full((h, w), np.nan)
    sparse[v[keep], u[keep]] = points_cam[keep, 2]
    hits = []
    for r in np.where(np.isfinite(sparse).any(axis=1))[0]:
        cols = np.where(np.isfinite(sparse[r]))[0]
        d = sparse[r, cols]
        jumps = np.where((np.diff(cols) <= 6) & (np.abs(np.log(d[1:] / d[:-1])) > 0.3))[0]
        hits += [edges[r, (cols[j] + cols[j + 1]) // 2] for j in jumps]
    assert len(hits) > 20, "too few lidar depth edges to judge the alignment"
    return float(np.mean(hits) / edges.mean())


def _points_in_camera(frame: int) -> np.ndarray:
    calib = read_raw_calibration(DAY)
    scan = read_velodyne(DAY / DRIVE / "velodyne_points" / "data" / f"{frame:010d}.bin")
    X = (np.c_[scan[:, :3], np.ones(len(scan))] @ calib.T_cam_velo(2).T)[:, :3]
    return X[X[:, 2] > 1.0]


def _perturbed(K: np.ndarray, pixels: float) -> dict[str, np.ndarray]:
    """K with its principal point moved by +-`pixels` along u and v, and its focal length 4 % off."""
    out = {}
    for name, i, d in (("cx+", 0, pixels), ("cx-", 0, -pixels), ("cy+", 1, pixels), ("cy-", 1, -pixels)):
        Kp = K.copy()
        Kp[i, 2] += d
        out[name] = Kp
    for f in (0.96, 1.04):  # zoom about the principal point
        out[f"f x{f}"] = np.diag([f, f, 1.0]) @ K + np.array([[0, 0, (1 - f) * K[0, 2]], [0, 0, (1 - f) * K[1, 2]],
                                                               [0, 0, 0]])
    return out


def test_the_bag_K_puts_the_lidar_edges_on_the_image_edges(path):
    """The real calibration checked against the real image: P_rect_02 / T_cam_velo beat a K moved by 6 px."""
    frames = list(read_frames(path["bag"]))
    points = [_points_in_camera(i) for i in FRAMES]
    score = lambda K: sum(lidar_edge_score(f.image, p, K) for f, p in zip(frames, points))  # noqa: E731
    true = score(frames[0].K)
    assert true > 2.0 * len(FRAMES)  # lidar depth edges sit on image edges well above the image's mean
    for name, K in _perturbed(frames[0].K, 6.0).items():
        assert true > score(K) * 1.05, name


def _camera_infos(bag: Path) -> list:
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/objdepth/depth/camera_info"]
        return [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]


def test_infer_on_native_frames_scales_K_with_the_resize_and_the_lidar_agrees(path):
    """The output depth is at the network size and its CameraInfo carries K scaled by (w/1242, h/375): that K
    puts the real lidar's depth edges on the edges of the image resized as the network saw it."""
    gt = list(read_frames(path["bag"]))
    preds = list(read_predictions(path["pred"]))
    infos = _camera_infos(path["pred"])
    assert [p.stamp_ns for p in preds] == [f.stamp_ns for f in gt] and len(infos) == len(gt)
    sx, sy = NET[0] / W, NET[1] / H
    K_expected = scale_intrinsics(gt[0].K, sx, sy)
    for p, info in zip(preds, infos):
        assert p.depth.shape == (NET[1], NET[0]) and np.isfinite(p.depth).all() and (p.depth > 0).all()
        assert (info.width, info.height) == NET
        K = np.asarray(info.k).reshape(3, 3)
        np.testing.assert_allclose(K, K_expected, rtol=1e-12)
        np.testing.assert_allclose(np.asarray(info.p).reshape(3, 4)[:, :3], K_expected, rtol=1e-12)
        np.testing.assert_allclose(p.K, K_expected, rtol=1e-12)
    np.testing.assert_allclose(K_expected[0], [721.5377 * sx, 0, 609.5593 * sx])
    np.testing.assert_allclose(K_expected[1], [0, 721.5377 * sy, 172.854 * sy])
    small = [cv2.resize(f.image, NET, interpolation=cv2.INTER_AREA) for f in gt]  # what Perception does
    points = [_points_in_camera(i) for i in FRAMES]
    score = lambda K: sum(lidar_edge_score(im, p, K) for im, p in zip(small, points))  # noqa: E731
    true = score(K_expected)
    # a K scaled with a 6 % error on either axis, moved by 2 output pixels or zoomed 4 % fits worse (fixed data:
    # the margins, 4 % and more, do not vary between runs). Not cy - 2: over the whole 78-frame fragment the
    # alignment peaks about 1 px (full size) above cy, and 2 output pixels up ties with K (docs/kitti.md)
    wrong = {"fy 6 % off": scale_intrinsics(gt[0].K, sx, sy * 1.06),
             "fx 6 % off": scale_intrinsics(gt[0].K, sx * 1.06, sy)}
    wrong.update({k: v for k, v in _perturbed(K_expected, 2.0).items() if k != "cy-"})
    for name, K in wrong.items():
        assert true > score(K) * 1.02, name


def test_eval_depth_uses_the_garg_crop_at_kitti_size(path):
    result = json.loads(path["depth_json"].read_text())
    assert result["crop"] is True and result["frames"] == len(FRAMES)
    top, bottom, left, right = GARG_1242x375
    expected = 0
    for f in read_frames(path["bag"]):
        d = f.depth[top:bottom, left:right]
        expected += int((np.isfinite(d) & (d > 1e-3) & (d < 80.0)).sum())
    assert result["pixels"] == expected and 0 < expected < sum(DEPTH_PIXELS)
    for key in ("abs_rel", "a1"):
        assert np.isfinite(result["unscaled"][key]) and np.isfinite(result["median_scaled"][key])


def test_viz_draws_every_real_frame(path):
    panels = sorted((path["tmp"] / "viz" / "frames").glob("*.png"))
    assert len(panels) == len(FRAMES)
    sheet = cv2.imread(str(path["tmp"] / "viz" / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[0] > 100 and sheet.std() > 5  # a picture, not a blank


def test_the_node_replays_the_real_bag_at_10_hz_as_offline_inference(path):
    """`objdepth play` (rate 1: the bag's 10 Hz) into the live node with recording on: one prediction per
    frame, the same depth and CameraInfo as `objdepth infer`, and the node's status reports its latency."""
    rec, tmp = path["tmp"] / "recording", path["tmp"]
    params = tmp / "params.yaml"
    params.write_text("objdepth:\n  ros__parameters:\n    threads: 1\n    perception:\n      objects: false\n")
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), OMP_NUM_THREADS="1")
    log = replay_through_node(path["bag"], path["ckpt"], params, rec, env, len(FRAMES), wait_s=60)
    latency = re.search(r"latency (\d+) ms", log[-1])
    assert latency and int(latency.group(1)) > 0
    live, offline = list(read_predictions(rec)), list(read_predictions(path["pred"]))
    assert [p.stamp_ns for p in live] == [p.stamp_ns for p in offline]
    for a, b in zip(live, offline):
        np.testing.assert_allclose(a.depth, b.depth, rtol=1e-5)
        np.testing.assert_array_equal(a.K, b.K)
    assert [(i.width, i.height, list(i.k)) for i in _camera_infos(rec)] == \
           [(i.width, i.height, list(i.k)) for i in _camera_infos(path["pred"])]
