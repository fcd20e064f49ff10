"""The static test and the scale target on a pretrained ObjectNet's detections, against the ground truth.

For windows of held-out drives, ObjectNet detects cars in the three frames (clean frames, as in
training), the detections own instance masks and are associated as in `objdepth train`, and the static
test runs with the exact depth and camera motion, so that only the detector's errors are measured. For
each rule (the paper's wording "close enough" as a two-sided test with a cap, or the former one-sided
test) it reports how many associated detections pass, how many of those are moving cars (the ground-truth
box that owns the same instance says so), and the error of the scale target (median or mean over the
passing detections of tran(L_s L_t^-1)) against the true camera translation, in metres. It also scores
the detector on colour-jittered frames against clean ones (how much of it the jitter costs).

    .venv/bin/python experiments/static_test_check.py --checkpoint runs/objnet/checkpoints/last.pt \
        --bags bags/table2/drive_101 bags/table2/drive_102 --json runs/static_test_check.json
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional

from objdepth_ros.geometry.cuboid import object_pose
from objdepth_ros.model.checkpoint import load_checkpoint
from objdepth_ros.selfsup.motion import StaticTestConfig, masked_median, object_errors, static_rule
from objdepth_ros.selfsup.warp import relative_object_transforms
from objdepth_ros.train.augment import AugmentConfig
from objdepth_ros.train.frame_cache import load_bag_store
from objdepth_ros.train.objects import FrameObjects, build_object_inputs
from objdepth_ros.train.windows import WindowConfig, WindowDataset, collate_windows


def detect(models, images: torch.Tensor, K: torch.Tensor, size: tuple[int, int]) -> list[FrameObjects]:
    """ObjectNet on (F, 3, H, W) frames at its own size; detections in the pixels of `size` (w, h)."""
    w_in, h_in = models.objects.input_size
    x = functional.interpolate(images, size=(h_in, w_in), mode="bilinear", align_corners=False, antialias=True) \
        if images.shape[-2:] != (h_in, w_in) else images
    with torch.no_grad():
        dets = models.objects.decode(models.objects(x), K.expand(len(x), 3, 3), image_size=size)
    return [FrameObjects(object_pose(d.center.float(), d.rotation_y.float()), d.box2d.float(), d.size.float(),
                         d.score.float()) for d in dets]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--bags", nargs="+", required=True)
    ap.add_argument("--every", type=int, default=4, help="use every n-th window")
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    models, _ = load_checkpoint(args.checkpoint)
    models.eval()
    size = tuple(models.config.input_size)
    obj_size = tuple(models.config.objects_input_size)
    base = StaticTestConfig(two_sided=False, max_object_error=None, max_background_ratio=None)
    rules = {  # name -> the static test's settings
        "one-sided (the former test)": base,
        "two-sided, e_obj <= 0.2": replace(base, two_sided=True, max_object_error=0.2),
        "one-sided, e_cam <= 1.5 e_background": replace(base, max_background_ratio=1.5),
        "one-sided, e_cam <= 2 e_background": replace(base, max_background_ratio=2.0),
        "one-sided, e_cam <= 3 e_background": replace(base, max_background_ratio=3.0),
    }
    cfg = base
    pairs: list[tuple[float, float, bool]] = []  # (e_cam, e_obj, moving) of every associated detection
    counts = {r: {"passed": 0, "moving_passed": 0, "errors": {}} for r in rules}
    jitter = {"clean": [], "jittered": []}
    associated = 0
    ratios: dict[str, list[float]] = {}  # implied / true camera translation per pair (median target, centre form)
    for bag in args.bags:
        stores = [load_bag_store(bag, size)]
        big = [load_bag_store(bag, obj_size)] if obj_size != size else None
        ds = WindowDataset(stores, WindowConfig(size=size), AugmentConfig(enabled=False), object_stores=big)
        jit = WindowDataset(stores, WindowConfig(size=size), AugmentConfig(flip_p=0.0, color_p=1.0),
                            object_stores=big)
        for v in range(0, len(ds), args.every):
            batch = collate_windows([ds[v]])
            images = batch.get("color_objects", batch["color"])[0]
            K = batch["K_unflipped"][0]
            frames = detect(models, images, K, size)
            gt = batch["boxes"][0]
            moving_ids = {b.track_id for b in gt[1] if b.moving}
            objs = build_object_inputs([frames], batch["instances"], max_objects=16)
            T = batch["T_gt"]  # (1, 2, 4, 4) exact camera motion
            depth = torch.nan_to_num(batch["depth"], nan=1e3)[:, None]
            target, sources = batch["color"][:, 1], batch["color"][:, [0, 2]]
            for j in range(2):
                e_c, e_o, px, e_bg = object_errors(target, sources[:, j], depth, batch["K"], T[:, j], objs.L_t,
                                             objs.L_s[:, j], objs.valid[:, j], objs.slot_map)
                ok = objs.valid[:, j] & (px >= cfg.min_pixels)
                associated += int(ok.sum())
                targets = {  # the scale target per object: the paper's tran(L_s L_t^-1), or its centre form
                    "tran(L_s L_t^-1)": relative_object_transforms(objs.L_t, objs.L_s[:, j])[..., :3, 3],
                    "c_s - R_cam c_t": centre_targets(objs.L_t, objs.L_s[:, j], T[:, j]),
                }
                moving = torch.tensor([[int(i) in moving_ids for i in objs.ids[0]]])
                pairs += [(float(a), float(b), float(a / e_bg[0]), bool(m))
                          for a, b, m, k in zip(e_c[0], e_o[0], moving[0], ok[0]) if k]
                border = border_slots(objs.slot_map, objs.valid.shape[-1])
                t_true = T[0, j, :3, 3]
                for sub, keep in (("all static", None), ("static, mask off the image border", ~border)):
                    static = ok & static_rule(e_c, e_o, e_bg, rules["one-sided, e_cam <= 3 e_background"])
                    static = static if keep is None else static & keep
                    if bool(static.any()):
                        value = masked_median(targets["c_s - R_cam c_t"], static)[0]
                        ratios.setdefault(sub, []).append(float(value @ t_true / (t_true @ t_true)))
                for name, rule in rules.items():
                    static = ok & static_rule(e_c, e_o, e_bg, rule)
                    c = counts[name]
                    c["passed"] += int(static.sum())
                    c["moving_passed"] += int((static & moving).sum())
                    if not bool(static.any()):
                        continue
                    for tname, t_obj in targets.items():
                        for stat, value in (("median", masked_median(t_obj, static)[0]),
                                            ("mean", t_obj[0][static[0]].mean(0))):
                            err = float((value - T[0, j, :3, 3]).abs().sum())
                            c["errors"].setdefault(f"{stat} of {tname}", []).append(err)
            # ObjectNet on colour-jittered frames (what it was fed before) against the same frames clean, both
            # from the depth-size frames so that only the jitter differs
            jb = collate_windows([jit[v]])
            for key, imgs in (("clean", batch["color"][0]), ("jittered", jb["color_aug"][0])):
                jitter[key].append(_recall(detect(models, imgs, K, size)[1], gt[1]))
    out = {"checkpoint": args.checkpoint, "bags": args.bags, "associated_object_source_pairs": associated,
           "rules": {}, "detector_recall_iou05": {k: float(np.nanmean(v)) for k, v in jitter.items()},
           "scale_target_ratio": {k: {"pairs": len(v), "median": float(np.median(v)), "mean": float(np.mean(v))}
                                  for k, v in ratios.items()}}
    for name, c in counts.items():
        out["rules"][name] = {"passed": c["passed"], "moving_passed": c["moving_passed"],
                              "scale_target_error_m": {k: _stats(v) for k, v in c["errors"].items()}}
    for label, flag in (("static", False), ("moving", True)):
        sel = np.array([(a, b, c) for a, b, c, m in pairs if m == flag]).reshape(-1, 3)
        out[f"errors_{label}"] = {"count": len(sel), **{f"{name}_p{q}": float(np.percentile(sel[:, i], q))
                                  for i, name in enumerate(("e_cam", "e_obj", "e_cam/e_background"))
                                  for q in (10, 50, 90) if len(sel)}}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1))
    print(json.dumps(out, indent=1))
    return 0


def border_slots(slot_map: torch.Tensor, slots: int) -> torch.Tensor:
    """(B, N) True where the object's target-frame mask reaches the left, right or bottom image border."""
    edge = torch.cat([slot_map[:, :, 0], slot_map[:, :, -1], slot_map[:, -1, :]], 1)  # (B, 2H + W)
    hit = torch.zeros(slot_map.shape[0], slots + 1, dtype=torch.bool)
    hit.scatter_(1, edge.long(), True)
    return hit[:, 1:]


def centre_targets(L_t: torch.Tensor, L_s: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """c_s - R_cam c_t (B, N, 3): where a static object's centre says the camera went, with the camera's
    rotation instead of the detections' relative rotation (whose error, times the object's distance, adds
    to tran(L_s L_t^-1): 0.05 rad at 20 m is 1 m)."""
    R = T[:, None, :3, :3]
    return L_s[..., :3, 3] - (R @ L_t[..., :3, 3:])[..., 0]


def _stats(v: list[float]) -> dict:
    return {"pairs": len(v), "median": float(np.median(v)) if v else None, "mean": float(np.mean(v)) if v else None}


def _recall(dets: FrameObjects, gt: list) -> float:
    """Share of the frame's cars taller than 25 px (at this size: scaled) found at 2D IoU 0.5."""
    from objdepth_ros.geometry.iou import iou_2d

    boxes = [b.box2d for b in gt if b.class_name == "Car" and b.box2d[3] - b.box2d[1] > 8]
    if not boxes:
        return float("nan")
    if len(dets) == 0:
        return 0.0
    iou = iou_2d(np.asarray(boxes, dtype=np.float64), dets.box2d.numpy().astype(np.float64))
    return float((iou.max(1) >= 0.5).mean())


if __name__ == "__main__":
    raise SystemExit(main())
