"""Objects of a training window -> the tensors of the object-aware loss (poses, association, masks).

Each frame's objects (ObjectNet detections or ground-truth boxes) become a `FrameObjects`. For every
target object the instance mask decides which target pixels it owns (paper Sec. III-C, "masks"):

- ground truth: the instance whose id is the box's track id (the bag schema's contract);
- detections: the instance id covering the largest share of the detection's 2D box, if that share is at
  least `min_mask_fraction`; when two detections claim one instance, the higher score keeps it.

Target objects are then associated with each source frame's objects by the paper's score
(`selfsup.association`: greedy one-to-one above a minimum score by default, or the paper's per-target best
with `association="best"` and `min_score=0`), and everything is padded into L_t (B, N, 4, 4), L_s (B, S, N, 4, 4),
object_valid (B, S, N) and the target slot map (B, H, W) that `selfsup.losses.photometric_loss` takes.
Poses keep their autograd graph, so joint fine-tuning reaches the ObjectNet head through them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..records import ObjectBox
from ..selfsup.association import MIN_SCORE, association_scores, match
from ..selfsup.warp import slot_map_from_instances


@dataclass
class FrameObjects:
    """The objects of one frame as tensors: pose L (n, 4, 4), box2d (n, 4), size (n, 3), score (n,)."""

    pose: torch.Tensor
    box2d: torch.Tensor
    size: torch.Tensor
    score: torch.Tensor
    track_id: torch.Tensor | None = None  # (n,) instance ids, known for ground truth

    def __len__(self) -> int:
        return int(self.pose.shape[0])

    @classmethod
    def from_boxes(cls, boxes: list[ObjectBox], dtype: torch.dtype = torch.float32) -> FrameObjects:
        if not boxes:
            z = torch.zeros
            return cls(z(0, 4, 4, dtype=dtype), z(0, 4, dtype=dtype), z(0, 3, dtype=dtype), z(0, dtype=dtype),
                       torch.zeros(0, dtype=torch.int64))
        return cls(
            pose=torch.as_tensor(np.stack([b.pose() for b in boxes]), dtype=dtype),
            box2d=torch.as_tensor(np.stack([np.asarray(b.box2d, np.float64) for b in boxes]), dtype=dtype),
            size=torch.as_tensor(np.stack([np.asarray(b.size, np.float64) for b in boxes]), dtype=dtype),
            score=torch.as_tensor([float(b.score) for b in boxes], dtype=dtype),
            track_id=torch.as_tensor([int(b.track_id) for b in boxes], dtype=torch.int64),
        )

    def top(self, k: int) -> FrameObjects:
        """The k highest-scoring objects (all when fewer)."""
        if len(self) <= k:
            return self
        idx = torch.argsort(self.score.detach(), descending=True)[:k]
        tid = None if self.track_id is None else self.track_id[idx]
        return FrameObjects(self.pose[idx], self.box2d[idx], self.size[idx], self.score[idx], tid)


def instance_ids_from_masks(objects: FrameObjects, instances: torch.Tensor, min_fraction: float) -> torch.Tensor:
    """Instance id (n,) owned by each object in the (H, W) mask `instances`, 0 where none qualifies."""
    n = len(objects)
    ids = torch.zeros(n, dtype=torch.int64)
    if n == 0:
        return ids
    H, W = instances.shape
    inst = instances.cpu()
    if objects.track_id is not None:  # ground truth: the mask carries the track id
        present = torch.isin(objects.track_id, inst.unique())
        return torch.where(present, objects.track_id, ids)
    boxes = objects.box2d.detach().cpu().float()
    scores = objects.score.detach().cpu().float()
    claimed: dict[int, float] = {}
    owner: dict[int, int] = {}
    for i in range(n):
        x0, y0 = int(max(0, np.floor(float(boxes[i, 0])))), int(max(0, np.floor(float(boxes[i, 1]))))
        x1, y1 = int(min(W, np.ceil(float(boxes[i, 2])) + 1)), int(min(H, np.ceil(float(boxes[i, 3])) + 1))
        if x1 <= x0 or y1 <= y0:
            continue
        patch = inst[y0:y1, x0:x1].reshape(-1)
        patch = patch[patch > 0]
        if patch.numel() == 0:
            continue
        values, counts = patch.unique(return_counts=True)
        best = int(torch.argmax(counts))
        if counts[best] < min_fraction * (x1 - x0) * (y1 - y0):
            continue
        vid, score = int(values[best]), float(scores[i])
        if vid in claimed and claimed[vid] >= score:
            continue
        if vid in owner:
            ids[owner[vid]] = 0
        claimed[vid], owner[vid] = score, i
        ids[i] = vid
    return ids


@dataclass
class ObjectInputs:
    """Padded object tensors for `photometric_loss`, `static_test` and `scale_loss`."""

    L_t: torch.Tensor  # (B, N, 4, 4)
    L_s: torch.Tensor  # (B, S, N, 4, 4)
    valid: torch.Tensor  # (B, S, N) bool: owns pixels and is associated in source s
    slot_map: torch.Tensor  # (B, H, W) long
    ids: torch.Tensor  # (B, N) instance id per slot (0 = none)
    counts: dict[str, float]  # objects per target frame, with pixels, associated (for logging)
    size: torch.Tensor | None = None  # (B, N, 3) l, h, w of the target-frame boxes (padding: 1)


def build_object_inputs(
    frames: list[list[FrameObjects]],
    instances: torch.Tensor,
    max_objects: int = 16,
    min_mask_fraction: float = 0.2,
    target_index: int = 1,
    association: str = "one_to_one",
    min_score: float = MIN_SCORE,
) -> ObjectInputs:
    """frames[b][f]: objects of frame f of window b (frame `target_index` is the target); instances
    (B, F, H, W). Sources are the other frames in order. `association` and `min_score`: how targets meet
    source objects (`selfsup.association.match`; config `objects.association`, `objects.association_min_score`)."""
    B, F, H, W = instances.shape
    sources = [f for f in range(F) if f != target_index]
    S = len(sources)
    ref = next((fo.pose for win in frames for fo in win if len(fo)), None)
    dtype = ref.dtype if ref is not None else torch.float32
    device = instances.device
    per_sample = []
    n_det = n_px = n_assoc = 0
    for b in range(B):
        tgt = frames[b][target_index].top(max_objects)
        ids = instance_ids_from_masks(tgt, instances[b, target_index], min_mask_fraction)
        keep = torch.nonzero(ids > 0).reshape(-1)
        n_det += len(tgt)
        n_px += int(keep.numel())
        poses_s, valid_s = [], []
        for f in sources:
            src = frames[b][f]
            pose = torch.eye(4, dtype=dtype, device=device).expand(int(keep.numel()), 4, 4)
            ok = torch.zeros(int(keep.numel()), dtype=torch.bool)
            if keep.numel() and len(src):
                scores = association_scores(
                    tgt.box2d[keep].detach(), tgt.pose[keep, :3, 3].detach(), tgt.size[keep].detach(),
                    src.box2d.detach(), src.pose[:, :3, 3].detach(), src.size.detach(),
                )
                partner = torch.as_tensor(match(scores, association, min_score))
                ok = partner >= 0
                pose = torch.where(ok.to(device)[:, None, None], src.pose[partner.clamp(min=0)], pose)
                n_assoc += int(ok.sum())
            poses_s.append(pose)
            valid_s.append(ok)
        per_sample.append((tgt.pose[keep], ids[keep], poses_s, valid_s, tgt.size[keep]))

    N = max(1, max(int(p[1].numel()) for p in per_sample))
    eye = torch.eye(4, dtype=dtype, device=device)
    valid = torch.zeros(B, S, N, dtype=torch.bool, device=device)
    obj_ids = torch.zeros(B, N, dtype=torch.int64, device=device)
    rows_t, rows_s = [], []
    sizes = torch.ones(B, N, 3, dtype=dtype, device=device)
    for b, (lt, ids, poses_s, valid_s, size) in enumerate(per_sample):
        n = int(ids.numel())
        pad = eye.expand(N - n, 4, 4)
        rows_t.append(torch.cat([lt, pad], 0))
        sizes[b, :n] = size.detach().to(device, dtype)
        rows_s.append(torch.stack([torch.cat([p, pad], 0) for p in poses_s]))
        obj_ids[b, :n] = ids.to(device)
        for j in range(S):
            valid[b, j, :n] = valid_s[j].to(device)
    L_t = torch.stack(rows_t)
    L_s = torch.stack(rows_s)
    slot_map = slot_map_from_instances(instances[:, target_index], obj_ids, obj_ids > 0)
    counts = {"per_frame": n_det / B, "with_pixels": n_px / B, "associated": n_assoc / max(1, B * S)}
    return ObjectInputs(L_t, L_s, valid, slot_map, obj_ids, counts, sizes)
