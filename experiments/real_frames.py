"""Score a checkpoint on real KITTI frames: depth against the lidar, cuboids against lidar clusters.

The frames are a KITTI raw drive laid out by `experiments/real_kitti_fragment.py` (images, velodyne,
calib; no OXTS needed). Each selected frame goes through `runtime.Perception` in stream order, exactly as
the node would see it at the native 1242x375 (K from P_rect_02), and is scored with the Eigen protocol
(`evaluation.depth.DepthEvaluator`, Garg crop, depth in (1e-3, 80) m), unscaled and median-scaled. The
trivial model is scored beside it on the same pixels: one constant depth per image, which median scaling
turns into the ground truth's median (so only its median-scaled numbers mean something).

Cuboids: a published cuboid counts as "on a lidar cluster" when at least `--min-points` lidar returns lie
inside its 3D box (camera frame, the box as published); the share of such cuboids is the figure of issue 26
item 4 (at least half). Ground truth boxes are not needed for it.

Writes OUT/real_frames.json and OUT/contact_sheet.png (every frame: image + cuboids, predicted depth, error
against the lidar), and prints one summary line.

    python experiments/real_frames.py --checkpoint runs/demo/full/checkpoints/last.pt \\
        --raw bags/kitti_real_raw --frames 40-77 --out runs/real_eval
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from objdepth_ros.atomic import write_text
from objdepth_ros.evaluation.depth import DepthEvaluator
from objdepth_ros.kitti.calib import read_raw_calibration
from objdepth_ros.kitti.lidar import lidar_depth_map, read_velodyne
from objdepth_ros.records import Frame, ObjectBox
from objdepth_ros.runtime.perception import Perception, PerceptionConfig
from objdepth_ros.viz.panels import contact_sheet, render_panel, write_png

CAMERA = 2
FRAME_DT_NS = 100_000_000  # the nominal 10 Hz of KITTI raw drives


def frame_range(text: str) -> list[int]:
    first, _, last = text.partition("-")
    return list(range(int(first), int(last or first) + 1))


def find_drive(raw: Path) -> Path:
    drives = sorted(raw.glob("*/*_sync"))
    if len(drives) != 1:
        raise SystemExit(f"{raw}: expected exactly one ROOT/YYYY_MM_DD/<drive>_sync folder, found {len(drives)}")
    return drives[0]


def read_image(drive: Path, frame: int) -> np.ndarray:
    """RGB image of `frame` of the drive's camera, or a one-line exit naming the missing file."""
    bgr = cv2.imread(str(drive / f"image_0{CAMERA}" / "data" / f"{frame:010d}.png"), cv2.IMREAD_COLOR)
    if bgr is None:
        raise SystemExit(f"{drive}: frame {frame} has no readable image_0{CAMERA} PNG")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def points_in_box(points_cam: np.ndarray, box: ObjectBox) -> int:
    """Lidar points (N, 3), camera frame, inside the box (centre, (l, h, w) along the object's x, y, z)."""
    L = box.pose()
    local = (points_cam - L[:3, 3]) @ L[:3, :3]  # R^T (p - c)
    half = np.asarray(box.size) / 2.0
    return int(np.all(np.abs(local) <= half, axis=1).sum())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--raw", type=Path, required=True, help="KITTI raw root holding one drive")
    parser.add_argument("--frames", type=frame_range, default=frame_range("40-77"),
                        help="frames A-B in stream order (default 40-77, the held-out real test)")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--min-points", type=int, default=10, help="lidar returns inside a cuboid that count")
    parser.add_argument("--score-threshold", type=float, default=None, help="ObjectNet threshold (checkpoint's)")
    parser.add_argument("--no-sheet", action="store_true", help="skip the contact sheet")
    parser.add_argument("--no-objects", action="store_true", help="depth and ego-motion only (a baseline)")
    parser.add_argument("--scale-source", choices=("depth", "motion", "ground"), default=None,
                        help="runtime scale source (default: PerceptionConfig's)")
    args = parser.parse_args(argv)

    drive = find_drive(args.raw)
    scale_source = {"scale_source": args.scale_source} if args.scale_source else {}
    calib = read_raw_calibration(drive.parent)
    K = calib.K(CAMERA)
    size = calib.S_rect[CAMERA]
    P = calib.P_velo_to_image(CAMERA)
    T_cam_velo = calib.T_cam_velo(CAMERA)
    config = PerceptionConfig(score_threshold=args.score_threshold, objects=not args.no_objects, **scale_source)
    perception = Perception.from_checkpoint(args.checkpoint, config)
    perception.warm_up()
    model, const = DepthEvaluator(), DepthEvaluator()
    panels, labels, cuboids, on_cluster, per_frame = [], [], 0, 0, []
    started = time.perf_counter()
    for n, i in enumerate(args.frames):
        image = read_image(drive, i)
        scan = read_velodyne(drive / "velodyne_points" / "data" / f"{i:010d}.bin")
        gt = lidar_depth_map(scan, P, size)
        result = perception.process(1_600_000_000_000_000_000 + n * FRAME_DT_NS, image, K.copy(), "camera")
        pred = result.prediction
        model.add(pred.depth, gt)
        const.add(np.full_like(gt, 10.0), gt)
        pts = scan[:, :3] @ T_cam_velo[:3, :3].T + T_cam_velo[:3, 3]
        hits = [points_in_box(pts, box) for box in pred.objects]
        cuboids += len(hits)
        on_cluster += sum(h >= args.min_points for h in hits)
        per_frame.append({"frame": i, "cuboids": len(hits), "points_in_cuboids": hits,
                          "median_ratio": model.ratios[-1]})
        if not args.no_sheet:
            panels.append(render_panel(Frame(0, "camera", image, K, depth=gt), pred, max_tile_width=620))
            labels.append(f"frame {i}")
    seconds = time.perf_counter() - started
    res, cres = model.result(), const.result()
    summary = {
        "checkpoint": str(args.checkpoint),
        "frames": [args.frames[0], args.frames[-1]],
        "model": res,
        "constant": {"median_scaled": cres["median_scaled"]},
        "scale_med_gt_over_pred": res["median_ratio"]["median"],
        "cuboids": {"published": cuboids, "on_lidar_cluster": on_cluster, "min_points": args.min_points,
                    "share": on_cluster / cuboids if cuboids else None},
        "per_frame": per_frame,
        "seconds": seconds,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    write_text(args.out / "real_frames.json", json.dumps(summary, indent=1))
    if panels:
        write_png(args.out / "contact_sheet.png", contact_sheet(panels, columns=3, tile_width=900, labels=labels))
    share = "-" if not cuboids else f"{on_cluster / cuboids:.2f}"
    print(f"frames {args.frames[0]}-{args.frames[-1]}: abs rel unscaled {res['unscaled']['abs_rel']:.3f}, "
          f"median-scaled {res['median_scaled']['abs_rel']:.3f} (d<1.25 {res['median_scaled']['a1']:.3f}), "
          f"scale med(D*)/med(D) {res['median_ratio']['median']:.3f}; constant median-scaled "
          f"{cres['median_scaled']['abs_rel']:.3f}; spread {res['spread']['pred_log_std']:.3f} vs gt "
          f"{res['spread']['gt_log_std']:.3f}; cuboids {cuboids}, on a lidar cluster {on_cluster} ({share}); "
          f"{seconds:.1f} s")


if __name__ == "__main__":
    main()
