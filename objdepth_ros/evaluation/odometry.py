"""Ego-motion metrics: the SfMLearner/Monodepth2 5-frame snippet ATE, and metric errors without scale fitting.

Poses are 4x4 `T_odom_camera` (camera-to-odom) per frame, in stamp order. The published protocol
(Monodepth2 `evaluate_pose.py`) forms local poses `inv(inv(G[i-1]) G[i])`, chains `track_length - 1` of them
from the identity (`dump_xyz`), aligns first points, fits one scale by least squares and reports
`sqrt(sum err^2) / N` (not a true RMSE) per snippet, mean and std over snippets. It is blind to scale, so
this module also reports what a user of metric odometry needs: the whole-trajectory ATE and the per-step
relative translation error with no scale fitting, and the ratio of predicted to true distance travelled.
"""

from __future__ import annotations

import numpy as np

TRACK_LENGTH = 5
# Steps shorter than this (metres of true motion) are left out of the per-step scale ratios: standing
# still makes the ratio meaningless.
MIN_STEP = 0.01


def _check_poses(poses: np.ndarray, name: str) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"{name}: expected poses of shape (N, 4, 4), got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        bad = np.flatnonzero(~np.isfinite(poses).all(axis=(1, 2)))
        raise ValueError(f"{name}: non-finite poses at indices {bad[:10].tolist()}")
    return poses


def local_poses(poses: np.ndarray) -> np.ndarray:
    """Monodepth2's local poses inv(inv(G[i-1]) @ G[i]) for i = 1..N-1: (N-1, 4, 4), maps frame i-1 to frame i."""
    poses = _check_poses(poses, "poses")
    return np.linalg.inv(np.linalg.inv(poses[:-1]) @ poses[1:])


def dump_xyz(local: np.ndarray) -> np.ndarray:
    """Positions (k+1, 3) from chaining k local poses from the identity, as Monodepth2's `dump_xyz`."""
    cam_to_world = np.eye(4)
    xyz = [cam_to_world[:3, 3].copy()]
    for T in local:
        cam_to_world = cam_to_world @ T
        xyz.append(cam_to_world[:3, 3].copy())
    return np.array(xyz)


def compute_ate(gt_xyz: np.ndarray, pred_xyz: np.ndarray) -> float:
    """SfMLearner's snippet ATE: align first points, LS scale sum(gt*pred)/sum(pred^2), sqrt(sum err^2)/N."""
    gt_xyz, pred_xyz = np.asarray(gt_xyz, dtype=np.float64), np.asarray(pred_xyz, dtype=np.float64)
    if gt_xyz.shape != pred_xyz.shape or gt_xyz.ndim != 2 or gt_xyz.shape[1] != 3:
        raise ValueError(f"compute_ate needs two (N, 3) arrays, got {gt_xyz.shape} and {pred_xyz.shape}")
    pred = pred_xyz + (gt_xyz[0] - pred_xyz[0])[None, :]
    denom = np.sum(pred**2)
    scale = np.sum(gt_xyz * pred) / denom if denom > 0 else 0.0
    return float(np.sqrt(np.sum((pred * scale - gt_xyz) ** 2)) / gt_xyz.shape[0])


def snippet_ates(gt_poses: np.ndarray, pred_poses: np.ndarray, track_length: int = TRACK_LENGTH) -> np.ndarray:
    """ATE of every snippet starting at frames 0..N-2, as Monodepth2 (tail snippets are shorter)."""
    gt_local = local_poses(gt_poses)
    pred_local = local_poses(pred_poses)
    if len(gt_local) != len(pred_local):
        raise ValueError(f"{len(gt_poses)} ground-truth poses but {len(pred_poses)} predicted poses")
    n = len(gt_local)
    return np.array(
        [
            compute_ate(dump_xyz(gt_local[i : i + track_length - 1]), dump_xyz(pred_local[i : i + track_length - 1]))
            for i in range(n)
        ]
    )


def _relative(poses: np.ndarray) -> np.ndarray:
    """Per-step motion inv(G[i-1]) G[i]: pose of camera i in camera i-1."""
    return np.linalg.inv(poses[:-1]) @ poses[1:]


def _rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angles of (..., 3, 3) matrices; atan2 of sine and cosine stays exact near zero."""
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    axis = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    return np.arctan2(np.linalg.norm(axis, axis=-1) / 2.0, cos)


def align_rigid(gt_xyz: np.ndarray, pred_xyz: np.ndarray) -> np.ndarray:
    """pred_xyz moved by the least-squares rotation and translation onto gt_xyz (Umeyama, no scale)."""
    mu_g, mu_p = gt_xyz.mean(0), pred_xyz.mean(0)
    H = (pred_xyz - mu_p).T @ (gt_xyz - mu_g)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return (pred_xyz - mu_p) @ R.T + mu_g


def trajectory_errors(gt_poses: np.ndarray, pred_poses: np.ndarray, min_step: float = MIN_STEP) -> dict:
    """Metric errors of one trajectory with NO scale alignment.

    - `ate`: RMSE of camera positions after expressing both trajectories in their first camera frame.
    - `ate_rigid`: RMSE after the best rotation + translation (no scale), the TUM-style ATE.
    - `rte`: mean norm of the per-step translation error (m per frame); `rte_percent`: summed error over
      the true distance travelled; `rre_deg`: mean per-step rotation error.
    - `scale_ratio`: predicted / true distance travelled (sum of step norms); `scale_ratio_median`: median
      of per-step ratios over steps with at least `min_step` m of true motion.
    """
    gt = _check_poses(gt_poses, "ground-truth poses")
    pred = _check_poses(pred_poses, "predicted poses")
    if len(gt) != len(pred):
        raise ValueError(f"{len(gt)} ground-truth poses but {len(pred)} predicted poses")
    if len(gt) < 2:
        raise ValueError("a trajectory needs at least 2 poses")
    gt_xyz = (np.linalg.inv(gt[0]) @ gt)[:, :3, 3]
    pred_xyz = (np.linalg.inv(pred[0]) @ pred)[:, :3, 3]
    rel_gt, rel_pred = _relative(gt), _relative(pred)
    step_gt = np.linalg.norm(rel_gt[:, :3, 3], axis=1)
    step_pred = np.linalg.norm(rel_pred[:, :3, 3], axis=1)
    err = np.linalg.norm(rel_pred[:, :3, 3] - rel_gt[:, :3, 3], axis=1)
    rot_err = _rotation_angle(np.swapaxes(rel_gt[:, :3, :3], 1, 2) @ rel_pred[:, :3, :3])
    moving = step_gt >= min_step
    distance = float(step_gt.sum())
    return {
        "frames": len(gt),
        "distance": distance,
        "ate": float(np.sqrt(np.mean(np.sum((pred_xyz - gt_xyz) ** 2, axis=1)))),
        "ate_rigid": float(np.sqrt(np.mean(np.sum((align_rigid(gt_xyz, pred_xyz) - gt_xyz) ** 2, axis=1)))),
        "rte": float(err.mean()),
        "rte_percent": float(100.0 * err.sum() / distance) if distance > 0 else None,
        "rre_deg": float(np.degrees(rot_err.mean())),
        "scale_ratio": float(step_pred.sum() / distance) if distance > 0 else None,
        "scale_ratio_median": float(np.median(step_pred[moving] / step_gt[moving])) if moving.any() else None,
    }


def evaluate_odometry(
    sequences: list[tuple[np.ndarray, np.ndarray]],
    names: list[str] | None = None,
    track_length: int = TRACK_LENGTH,
) -> dict:
    """Snippet ATE pooled over all sequences (mean, std) plus per-sequence and pooled metric errors.

    `sequences` holds (gt_poses, pred_poses) pairs, each (N, 4, 4) in stamp order; snippets never cross
    sequences. Pooled `ate` and `rte` weigh every frame / step equally; scale ratios pool distances.
    """
    if not sequences:
        raise ValueError("no trajectory to evaluate")
    names = names or [str(i) for i in range(len(sequences))]
    ates, per_seq, ratios = [], {}, []
    sq_err_sum, n_frames, err_sum, n_steps, dist, pred_dist = 0.0, 0, 0.0, 0, 0.0, 0.0
    for name, (gt, pred) in zip(names, sequences, strict=True):
        errs = trajectory_errors(gt, pred)
        seq_ates = snippet_ates(gt, pred, track_length)
        errs["snippet_ate"] = {"mean": float(seq_ates.mean()), "std": float(seq_ates.std())}
        per_seq[name] = errs
        ates.append(seq_ates)
        step_gt = np.linalg.norm(_relative(np.asarray(gt, dtype=np.float64))[:, :3, 3], axis=1)
        step_pred = np.linalg.norm(_relative(np.asarray(pred, dtype=np.float64))[:, :3, 3], axis=1)
        keep = step_gt >= MIN_STEP
        ratios.append(step_pred[keep] / step_gt[keep])
        sq_err_sum += errs["ate"] ** 2 * errs["frames"]
        n_frames += errs["frames"]
        err_sum += errs["rte"] * (errs["frames"] - 1)
        n_steps += errs["frames"] - 1
        dist += errs["distance"]
        pred_dist += (errs["scale_ratio"] or 0.0) * errs["distance"]
    ates, ratios = np.concatenate(ates), np.concatenate(ratios)
    return {
        "frames": n_frames,
        "snippets": len(ates),
        "track_length": track_length,
        "snippet_ate": {"mean": float(ates.mean()), "std": float(ates.std())},
        "ate": float(np.sqrt(sq_err_sum / n_frames)),
        "rte": err_sum / n_steps,
        "rte_percent": 100.0 * err_sum / dist if dist > 0 else None,
        "scale_ratio": pred_dist / dist if dist > 0 else None,
        "scale_ratio_median": float(np.median(ratios)) if len(ratios) else None,
        "sequences": per_seq,
    }
