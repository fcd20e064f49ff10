"""KITTI object benchmark: AP for 2D, BEV and 3D boxes, AP|R11 and AP|R40, AOS, as the devkit computes it.

The logic follows the official `evaluate_object.cpp` and its Python ports (kitti-object-eval-python,
mmdetection3d): `clean_data` (difficulty by 2D height > 40/25/25 px, occlusion <= 0/1/2, truncation <=
0.15/0.3/0.5; Van ignored for Car, Person_sitting for Pedestrian; detections lower than the minimum height
ignored; DontCare regions absorb unmatched detections in the 2D metric only), `compute_statistics` (greedy
matching per ground truth in order, overlap strictly above the class threshold: the highest-scoring
detection when collecting recall thresholds, the best-overlapping one when counting TP/FP), 41 score
thresholds from `get_thresholds`, interpolated precision `max(prec[i:])`, AP|R11 = mean of
`prec[0:41:4]`, AP|R40 = mean of `prec[1:41]`, AOS with similarity (1 + cos(delta alpha)) / 2.

Instead of the ports' per-frame, per-threshold loops, the matching runs vectorised over all frames and all
41 thresholds at once (one step per ground-truth index), so 3769 frames take seconds in NumPy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..geometry.iou import box_intersection_2d, iou_2d, iou_2d_pairs, iou_3d_pairs, iou_bev_pairs
from ..records import ObjectBox

CLASSES = ("Car", "Pedestrian", "Cyclist")
DIFFICULTIES = ("easy", "moderate", "hard")
MIN_HEIGHT = (40.0, 25.0, 25.0)  # px of KITTI's images (KITTI_IMAGE_HEIGHT high)
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.3, 0.5)
KITTI_IMAGE_HEIGHT = 375.0  # px: the height MIN_HEIGHT refers to
METRICS = ("bbox", "bev", "3d")
N_SAMPLE_PTS = 41
# the devkit's MIN_OVERLAP (same for 2D, BEV and 3D)
MIN_OVERLAP = {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}
# the Python ports' second ("loose") set: BEV and 3D at 0.5 for cars, 0.25 for pedestrians and cyclists
LOOSE_OVERLAP = {"Car": {"bbox": 0.7, "bev": 0.5, "3d": 0.5}, "Pedestrian": {"bbox": 0.5, "bev": 0.25, "3d": 0.25},
                 "Cyclist": {"bbox": 0.5, "bev": 0.25, "3d": 0.25}}
# neighbouring classes: their ground truth is ignored (neither TP nor FN) when evaluating the key class
NEIGHBOUR = {"car": "van", "pedestrian": "person_sitting"}


def difficulty_level(difficulty: str) -> int:
    """Index of a KITTI difficulty name into MIN_HEIGHT, MAX_OCCLUSION and MAX_TRUNCATION."""
    if difficulty not in DIFFICULTIES:
        raise ValueError(f"unknown KITTI difficulty {difficulty!r}; choose from {DIFFICULTIES}")
    return DIFFICULTIES.index(difficulty)


def meets_difficulty(height, occlusion, truncation, difficulty: str, height_scale: float = 1.0) -> np.ndarray:
    """Where a ground-truth box counts at a KITTI difficulty (the devkit's `cleanData`): 2D height above
    MIN_HEIGHT x `height_scale`, occlusion <= MAX_OCCLUSION and truncation <= MAX_TRUNCATION.

    The one definition of the difficulties: the evaluation ignores the other boxes of a class, ObjectNet
    pretraining makes them ignore regions. `height_scale` = image height / KITTI_IMAGE_HEIGHT keeps the
    height threshold's meaning at another resolution; 1 is the devkit's pixels.
    """
    k = difficulty_level(difficulty)
    return ((np.asarray(height, dtype=np.float64) > MIN_HEIGHT[k] * height_scale)
            & (np.asarray(occlusion) <= MAX_OCCLUSION[k]) & (np.asarray(truncation) <= MAX_TRUNCATION[k]))


def objects_meet_difficulty(objects: Sequence[ObjectBox], difficulty: str, image_height: float) -> np.ndarray:
    """`meets_difficulty` (n,) of the ObjectBoxes of an image `image_height` px high: the minimum box height
    is scaled from KITTI's 375 px to that height (25 px at 375 = 12.8 px at 192)."""
    box = np.array([o.box2d for o in objects], dtype=np.float64).reshape(-1, 4)
    occlusion = np.array([o.occlusion for o in objects], dtype=np.float64)
    truncation = np.array([o.truncation for o in objects], dtype=np.float64)
    return meets_difficulty(box[:, 3] - box[:, 1], occlusion, truncation, difficulty,
                            image_height / KITTI_IMAGE_HEIGHT)


@dataclass
class Boxes:
    """One frame's boxes as arrays (the devkit's annotation), in this project's conventions.

    `size` is (l, h, w); `center` the geometric centre (KITTI `location` minus h/2 in y).
    """

    name: np.ndarray  # (N,) str
    bbox: np.ndarray  # (N, 4) left, top, right, bottom
    truncated: np.ndarray  # (N,)
    occluded: np.ndarray  # (N,)
    alpha: np.ndarray  # (N,)
    size: np.ndarray  # (N, 3) l, h, w
    center: np.ndarray  # (N, 3)
    rotation_y: np.ndarray  # (N,)
    score: np.ndarray  # (N,)

    def __len__(self) -> int:
        return len(self.name)

    @classmethod
    def from_objects(cls, objects: Sequence[ObjectBox]) -> Boxes:
        """Boxes of `ObjectBox`es (ground truth or detections); alpha from rotation_y and the viewing ray."""
        n = len(objects)
        return cls(
            name=np.array([o.class_name for o in objects], dtype=object),
            bbox=np.array([o.box2d for o in objects], dtype=np.float64).reshape(n, 4),
            truncated=np.array([o.truncation for o in objects], dtype=np.float64),
            occluded=np.array([o.occlusion for o in objects], dtype=np.float64),
            alpha=np.array([o.alpha for o in objects], dtype=np.float64),
            size=np.array([o.size for o in objects], dtype=np.float64).reshape(n, 3),
            center=np.array([o.center for o in objects], dtype=np.float64).reshape(n, 3),
            rotation_y=np.array([o.rotation_y for o in objects], dtype=np.float64),
            score=np.array([o.score for o in objects], dtype=np.float64),
        )

    @classmethod
    def from_kitti(
        cls,
        name: Sequence[str],
        bbox: np.ndarray,
        truncated: np.ndarray | None = None,
        occluded: np.ndarray | None = None,
        alpha: np.ndarray | None = None,
        dimensions: np.ndarray | None = None,
        location: np.ndarray | None = None,
        rotation_y: np.ndarray | None = None,
        score: np.ndarray | None = None,
    ) -> Boxes:
        """Boxes from KITTI label columns: `dimensions` (l, h, w) as the Python ports store them (the label
        file's order is h, w, l), `location` the bottom-face centre; missing columns default to zeros."""
        n = len(name)

        def col(v, shape):
            return np.zeros(shape) if v is None else np.asarray(v, dtype=np.float64).reshape(shape)

        dims = col(dimensions, (n, 3))
        center = col(location, (n, 3)) - np.stack([np.zeros(n), dims[:, 1] / 2, np.zeros(n)], 1)
        return cls(np.asarray(name, dtype=object), col(bbox, (n, 4)), col(truncated, n), col(occluded, n),
                   col(alpha, n), dims, center, col(rotation_y, n), col(score, n))

    def select(self, idx: np.ndarray) -> Boxes:
        """The boxes at indices `idx`."""
        return Boxes(*(getattr(self, f)[idx] for f in ("name", "bbox", "truncated", "occluded", "alpha", "size",
                                                        "center", "rotation_y", "score")))

    def lower_names(self) -> np.ndarray:
        return np.array([str(s).lower() for s in self.name], dtype=object)

    def bev(self) -> np.ndarray:
        """(N, 5) x, z, l, w, ry for `geometry.iou.iou_bev`."""
        return np.column_stack([self.center[:, 0], self.center[:, 2], self.size[:, 0], self.size[:, 2],
                                self.rotation_y])

    def box3d(self) -> np.ndarray:
        """(N, 7) x, y, z, l, h, w, ry (geometric centre) for `geometry.iou.iou_3d`."""
        return np.column_stack([self.center, self.size, self.rotation_y])


@dataclass
class Curve:
    """Interpolated precision (and AOS) at the 41 recall positions of one class / metric / difficulty."""

    num_gt: int
    precision: np.ndarray  # (41,) interpolated, 0 beyond the reached recall
    recall: np.ndarray  # (41,) tp / (tp + fn) at the thresholds that exist, 0 after
    thresholds: np.ndarray  # (<= 41,) score thresholds
    aos: np.ndarray | None = None  # (41,) interpolated orientation similarity (2D metric only)

    @property
    def ap11(self) -> float | None:
        return float(self.precision[0::4].sum() / 11 * 100) if self.num_gt else None

    @property
    def ap40(self) -> float | None:
        return float(self.precision[1:].sum() / 40 * 100) if self.num_gt else None

    @property
    def aos11(self) -> float | None:
        return float(self.aos[0::4].sum() / 11 * 100) if self.num_gt and self.aos is not None else None

    @property
    def aos40(self) -> float | None:
        return float(self.aos[1:].sum() / 40 * 100) if self.num_gt and self.aos is not None else None


@dataclass
class DetectionResult:
    """Curves per class, metric ('bbox', 'bev', '3d') and difficulty; `to_json()` gives the AP tables."""

    frames: int
    min_overlaps: dict[str, dict[str, float]]
    min_height_scale: float = 1.0  # factor on the difficulties' minimum box heights (1: devkit pixels)
    curves: dict[str, dict[str, dict[str, Curve]]] = field(default_factory=dict)

    def ap(self, cls: str, metric: str, difficulty: str, r40: bool = True) -> float | None:
        curve = self.curves[cls][metric][difficulty]
        return curve.ap40 if r40 else curve.ap11

    def to_json(self) -> dict:
        out: dict = {"frames": self.frames, "min_height_scale": self.min_height_scale, "classes": {}}
        for cls, by_metric in self.curves.items():
            entry: dict = {
                "min_overlap": self.min_overlaps[cls],
                "num_gt": {d: c.num_gt for d, c in next(iter(by_metric.values())).items()},
            }
            for metric, by_diff in by_metric.items():
                entry[metric] = {"AP11": {d: c.ap11 for d, c in by_diff.items()},
                                 "AP40": {d: c.ap40 for d, c in by_diff.items()}}
                if metric == "bbox" and any(c.aos is not None for c in by_diff.values()):
                    entry["aos"] = {"AP11": {d: c.aos11 for d, c in by_diff.items()},
                                    "AP40": {d: c.aos40 for d, c in by_diff.items()}}
            out["classes"][cls] = entry
        return out


def get_thresholds(scores: np.ndarray, num_gt: int, num_sample_pts: int = N_SAMPLE_PTS) -> np.ndarray:
    """Score thresholds at roughly linearly spaced recall positions (the devkit's `getThresholds`)."""
    scores = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    current_recall = 0.0
    out = []
    for i, score in enumerate(scores):
        l_recall = (i + 1) / num_gt
        r_recall = (i + 2) / num_gt if i < len(scores) - 1 else l_recall
        if (r_recall - current_recall) < (current_recall - l_recall) and i < len(scores) - 1:
            continue
        out.append(score)
        current_recall += 1.0 / (num_sample_pts - 1.0)
    # more points than positions cannot be stored in the 41-point curve; the devkit's array ends there too
    return np.array(out[:num_sample_pts])


def resolve_min_overlaps(
    classes: Sequence[str], min_overlaps: dict[str, float | dict[str, float]] | None = None
) -> dict[str, dict[str, float]]:
    """Per class and metric thresholds; a class maps to one float (all metrics) or a dict by metric."""
    given = dict(MIN_OVERLAP) if min_overlaps is None else {**MIN_OVERLAP, **min_overlaps}
    out = {}
    for cls in classes:
        if cls not in given:
            raise ValueError(f"no minimum overlap for class {cls!r}; pass min_overlaps={{'{cls}': 0.5}}")
        v = given[cls]
        out[cls] = {m: float(v[m] if isinstance(v, dict) else v) for m in METRICS}
    return out


def evaluate_detection(
    gt: Sequence[Boxes],
    dt: Sequence[Boxes],
    classes: Sequence[str] = CLASSES,
    metrics: Sequence[str] = METRICS,
    min_overlaps: dict[str, float | dict[str, float]] | None = None,
    compute_aos: bool = True,
    min_height_scale: float = 1.0,
) -> DetectionResult:
    """KITTI AP over frames: gt[i] and dt[i] are the ground truth and detections of the same frame.

    `min_height_scale` multiplies the difficulties' minimum box heights (1: the devkit's pixels; image
    height / KITTI_IMAGE_HEIGHT evaluates smaller images as if they were KITTI's size).
    """
    if len(gt) != len(dt):
        raise ValueError(f"{len(gt)} ground-truth frames but {len(dt)} detection frames; they must pair up")
    unknown = set(metrics) - set(METRICS)
    if unknown:
        raise ValueError(f"unknown metrics {sorted(unknown)}; choose from {METRICS}")
    overlaps = resolve_min_overlaps(classes, min_overlaps)
    result = DetectionResult(frames=len(gt), min_overlaps=overlaps, min_height_scale=min_height_scale)
    gt_names = [g.lower_names() for g in gt]
    dt_names = [d.lower_names() for d in dt]
    for cls in classes:
        c = cls.lower()
        gt_sel = [np.flatnonzero((n == c) | (n == NEIGHBOUR.get(c, "\0"))) for n in gt_names]
        # detections of other classes still take part when lower than a minimum height (ignored, not -1)
        low = max(MIN_HEIGHT) * min_height_scale
        dt_sel = [np.flatnonzero((n == c) | (_height(d.bbox) < low)) for n, d in zip(dt_names, dt)]
        layout = _Layout(gt_sel, dt_sel)
        result.curves[cls] = {}
        for metric in metrics:
            ov = layout.overlaps(gt, dt, metric)
            min_ov = overlaps[cls][metric]
            dc_hit = layout.dontcare_hits(gt, gt_names, dt, min_ov) if metric == "bbox" else None
            result.curves[cls][metric] = {}
            for k, diff in enumerate(DIFFICULTIES):
                gt_ign, dt_ign, num_gt = layout.ignore_flags(gt, gt_names, dt, dt_names, c, k, min_height_scale)
                args = (ov, gt_ign, dt_ign, layout.dt_score, layout.gt_count, min_ov)
                thresholds = get_thresholds(_tp_scores(*args), num_gt) if num_gt else np.zeros(0)
                aos_on = compute_aos and metric == "bbox"
                tp, fp, fn, sim = _pr_counts(*args, thresholds, dc_hit, layout.gt_alpha if aos_on else None,
                                             layout.dt_alpha)
                result.curves[cls][metric][diff] = _curve(num_gt, thresholds, tp, fp, fn, sim if aos_on else None)
    return result


def _height(bbox: np.ndarray) -> np.ndarray:
    return np.abs(bbox[:, 3] - bbox[:, 1]) if len(bbox) else np.zeros(0)


class _Layout:
    """Per-class padded arrays over frames: relevant ground truth and detections of each frame in file
    order, frames sorted by ground-truth count (descending) so that step g of the matching touches only
    the prefix of frames that have a g-th ground truth."""

    def __init__(self, gt_sel: list[np.ndarray], dt_sel: list[np.ndarray]) -> None:
        self.gt_sel, self.dt_sel = gt_sel, dt_sel
        counts = np.array([len(s) for s in gt_sel], dtype=np.int64)
        self.order = np.argsort(-counts, kind="stable")
        self.gt_count = counts[self.order]
        F = len(gt_sel)
        self.G = int(counts.max()) if F else 0
        self.D = max((len(s) for s in dt_sel), default=0)
        self.dt_score = np.full((F, self.D), -np.inf)
        self.gt_alpha = np.zeros((F, self.G))
        self.dt_alpha = np.zeros((F, self.D))
        self._dt_frames, self._dt_pos, self._dt_idx = self._flat(dt_sel)
        self._gt_frames, self._gt_pos, self._gt_idx = self._flat(gt_sel)

    def _flat(self, sel: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
        """Row (in sorted frame order) and column of every selected box, plus per-row source indices."""
        rows = [np.full(len(sel[f]), r, dtype=np.int64) for r, f in enumerate(self.order)]
        cols = [np.arange(len(sel[f]), dtype=np.int64) for f in self.order]
        idx = [sel[f] for f in self.order]
        return np.concatenate(rows or [np.zeros(0, np.int64)]), np.concatenate(cols or [np.zeros(0, np.int64)]), idx

    def fill(self, gt: Sequence[Boxes], dt: Sequence[Boxes]) -> None:
        for r, f in enumerate(self.order):
            d, g = self._dt_idx[r], self._gt_idx[r]
            self.dt_score[r, : len(d)] = dt[f].score[d]
            self.dt_alpha[r, : len(d)] = dt[f].alpha[d]
            self.gt_alpha[r, : len(g)] = gt[f].alpha[g]

    def overlaps(self, gt: Sequence[Boxes], dt: Sequence[Boxes], metric: str) -> np.ndarray:
        """(F, D, G) overlaps of the relevant detection / ground-truth pairs of every frame."""
        self.fill(gt, dt)
        rows, dcol, gcol, dboxes, gboxes = [], [], [], [], []
        for r, f in enumerate(self.order):
            d, g = self._dt_idx[r], self._gt_idx[r]
            if not len(d) or not len(g):
                continue
            di, gi = np.meshgrid(np.arange(len(d)), np.arange(len(g)), indexing="ij")
            rows.append(np.full(di.size, r))
            dcol.append(di.ravel())
            gcol.append(gi.ravel())
            db, gb = _boxes_for(dt[f], metric)[d], _boxes_for(gt[f], metric)[g]
            dboxes.append(db[di.ravel()])
            gboxes.append(gb[gi.ravel()])
        ov = np.zeros((len(self.order), self.D, self.G))
        if rows:
            pair_iou = {"bbox": iou_2d_pairs, "bev": iou_bev_pairs, "3d": iou_3d_pairs}[metric]
            values = pair_iou(np.concatenate(dboxes), np.concatenate(gboxes))
            ov[np.concatenate(rows), np.concatenate(dcol), np.concatenate(gcol)] = values
        return ov

    def dontcare_hits(self, gt: Sequence[Boxes], gt_names: list[np.ndarray], dt: Sequence[Boxes],
                      min_ov: float) -> np.ndarray:
        """(F, D): detection covered by a DontCare region (intersection / detection area > min_ov)."""
        hit = np.zeros((len(self.order), self.D), dtype=bool)
        for r, f in enumerate(self.order):
            d = self._dt_idx[r]
            dc = gt[f].bbox[gt_names[f] == "dontcare"]
            if not len(d) or not len(dc):
                continue
            boxes = dt[f].bbox[d]
            area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
            inter = box_intersection_2d(boxes, dc)
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(inter > 0, inter / area[:, None], 0.0)
            hit[r, : len(d)] = (ratio > min_ov).any(axis=1)
        return hit

    def ignore_flags(self, gt: Sequence[Boxes], gt_names: list[np.ndarray], dt: Sequence[Boxes],
                     dt_names: list[np.ndarray], c: str, k: int,
                     height_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, int]:
        """The devkit's `clean_data` for class `c`, difficulty `k`: (F, G) and (F, D) flags in {-1, 0, 1}."""
        gt_ign = np.full((len(self.order), self.G), -1, dtype=np.int8)
        dt_ign = np.full((len(self.order), self.D), -1, dtype=np.int8)
        num_gt = 0
        for r, f in enumerate(self.order):
            g = self._gt_idx[r]
            if len(g):
                b = gt[f]
                same = gt_names[f][g] == c
                ignore = ~meets_difficulty(_height(b.bbox[g]), b.occluded[g], b.truncated[g], DIFFICULTIES[k],
                                           height_scale)
                flags = np.where(same & ~ignore, 0, 1)  # neighbours and ignored same-class boxes: 1
                gt_ign[r, : len(g)] = flags
                num_gt += int((flags == 0).sum())
            d = self._dt_idx[r]
            if len(d):
                small = _height(dt[f].bbox[d]) < MIN_HEIGHT[k] * height_scale
                same = dt_names[f][d] == c
                dt_ign[r, : len(d)] = np.where(small, 1, np.where(same, 0, -1))
        return gt_ign, dt_ign, num_gt


def _boxes_for(b: Boxes, metric: str) -> np.ndarray:
    return {"bbox": b.bbox, "bev": b.bev(), "3d": b.box3d()}[metric] if len(b) else np.zeros((0, 1))


def _tp_scores(ov, gt_ign, dt_ign, score, gt_count, min_ov) -> np.ndarray:
    """Scores of true positives when each ground truth takes the highest-scoring overlapping detection."""
    F, D, G = ov.shape
    assigned = np.zeros((F, D), dtype=bool)
    out = []
    for g in range(G):
        n = int((gt_count > g).sum())  # frames are sorted: the first n have a g-th ground truth
        ig = gt_ign[:n, g]
        cand = (dt_ign[:n] != -1) & ~assigned[:n] & (ov[:n, :, g] > min_ov)
        j = np.argmax(np.where(cand, score[:n], -np.inf), axis=1)
        rows = np.arange(n)
        found = cand[rows, j] & (ig != -1)
        is_tp = found & (ig == 0) & (dt_ign[:n][rows, j] == 0)
        out.append(score[:n][rows[is_tp], j[is_tp]])
        assigned[rows[found], j[found]] = True
    return np.concatenate(out) if out else np.zeros(0)


def _pr_counts(ov, gt_ign, dt_ign, score, gt_count, min_ov, thresholds, dc_hit, gt_alpha, dt_alpha):
    """TP, FP, FN and summed orientation similarity (T,) at each score threshold, all thresholds at once."""
    T = len(thresholds)
    F, D, G = ov.shape
    tp, fn, sim = np.zeros(T), np.zeros(T), np.zeros(T)
    if T == 0:
        return tp, np.zeros(T), fn, sim
    active = (dt_ign != -1)[None] & (score[None] >= thresholds[:, None, None])  # (T, F, D)
    assigned = np.zeros((T, F, D), dtype=bool)
    valid_det = dt_ign == 0
    ignored_det = dt_ign == 1
    for g in range(G):
        n = int((gt_count > g).sum())
        ig = gt_ign[:n, g]
        ovg = ov[:n, :, g]
        cand = active[:, :n] & ~assigned[:, :n] & (ovg > min_ov)[None]
        vcand = cand & valid_det[None, :n]
        icand = cand & ignored_det[None, :n]
        has_v, has_i = vcand.any(-1), icand.any(-1)
        # best overlap among valid detections (first on ties), else the first ignored one
        j = np.where(has_v, np.argmax(np.where(vcand, ovg[None], -1.0), -1), np.argmax(icand, -1))
        found = (has_v | has_i) & (ig != -1)[None]
        fn += ((~(has_v | has_i)) & (ig == 0)[None]).sum(1)
        is_tp = has_v & (ig == 0)[None]
        tp += is_tp.sum(1)
        if gt_alpha is not None:
            delta = gt_alpha[None, :n, g] - dt_alpha[np.arange(n)[None], j]
            sim += np.where(is_tp, (1.0 + np.cos(delta)) / 2.0, 0.0).sum(1)
        t_idx, f_idx = np.nonzero(found)
        assigned[t_idx, f_idx, j[t_idx, f_idx]] = True
    unmatched = active & ~assigned & valid_det[None]
    if dc_hit is not None:
        unmatched &= ~dc_hit[None]
    fp = unmatched.sum((1, 2)).astype(np.float64)
    return tp, fp, fn, sim


def _curve(num_gt, thresholds, tp, fp, fn, sim) -> Curve:
    T = len(thresholds)
    precision, recall = np.zeros(N_SAMPLE_PTS), np.zeros(N_SAMPLE_PTS)
    aos = np.zeros(N_SAMPLE_PTS) if sim is not None else None
    denom = tp + fp
    with np.errstate(invalid="ignore", divide="ignore"):
        precision[:T] = np.where(denom > 0, tp / denom, 0.0)
        recall[:T] = np.where(tp + fn > 0, tp / (tp + fn), 0.0)
        if aos is not None:
            aos[:T] = np.where(denom > 0, sim / denom, 0.0)
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    if aos is not None:
        aos = np.maximum.accumulate(aos[::-1])[::-1]
    return Curve(num_gt, precision, recall, np.asarray(thresholds), aos)


def ap_table_rows(result: DetectionResult, r40: bool = True) -> list[tuple[str, str, list[float | None]]]:
    """(class, metric, [easy, moderate, hard]) rows of AP (R40 or R11) for printing."""
    rows = []
    for cls, by_metric in result.curves.items():
        for metric, by_diff in by_metric.items():
            rows.append((cls, metric, [c.ap40 if r40 else c.ap11 for c in by_diff.values()]))
            if metric == "bbox" and any(c.aos is not None for c in by_diff.values()):
                rows.append((cls, "aos", [c.aos40 if r40 else c.aos11 for c in by_diff.values()]))
    return rows



# ------------------------------------------------------------------------- errors of matched boxes


DISTANCE_BINS = (0.0, 10.0, 20.0, 30.0, 40.0, 60.0, math.inf)  # metres of ground-truth depth z
MATCH_IOU_2D = 0.5


def match_2d(gt: Boxes, dt: Boxes, iou_thresh: float = MATCH_IOU_2D) -> list[tuple[int, int]]:
    """(ground truth, detection) index pairs: detections best score first, each takes the unmatched ground
    truth of highest 2D IoU >= `iou_thresh`."""
    if not len(gt) or not len(dt):
        return []
    iou = np.asarray(iou_2d(dt.bbox, gt.bbox))
    used = np.zeros(len(gt), dtype=bool)
    pairs = []
    for j in np.argsort(-dt.score, kind="stable"):
        cand = np.flatnonzero(~used & (iou[j] >= iou_thresh))
        if cand.size:
            g = int(cand[np.argmax(iou[j, cand])])
            used[g] = True
            pairs.append((g, int(j)))
    return pairs


def _pair_errors(gt: Boxes, dt: Boxes, pairs: list[tuple[int, int]]) -> np.ndarray:
    """(n, 7) per matched pair: signed depth error, BEV centre distance, absolute orientation error
    (rad, in [0, pi]), absolute l, h, w errors, and the ground truth's depth z."""
    idx = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    g, d = idx[:, 0], idx[:, 1]
    dz = dt.center[d, 2] - gt.center[g, 2]
    bev = np.hypot(dt.center[d, 0] - gt.center[g, 0], dz)
    dry = np.abs((dt.rotation_y[d] - gt.rotation_y[g] + np.pi) % (2 * np.pi) - np.pi)
    dsize = np.abs(dt.size[d] - gt.size[g])
    return np.column_stack([dz, bev, dry, dsize, gt.center[g, 2]])


def _error_stats(gt_z: np.ndarray, err: np.ndarray, lo: float, hi: float) -> dict:
    """Counts and errors of the ground truth with depth in [lo, hi) and of its matched detections."""
    e = err[(err[:, 6] >= lo) & (err[:, 6] < hi)]

    def med(v: np.ndarray) -> float | None:
        return float(np.median(v)) if len(v) else None

    return {
        "min": lo, "max": hi,
        "gt": int(((gt_z >= lo) & (gt_z < hi)).sum()), "matched": len(e),
        "depth_error_m": med(np.abs(e[:, 0])),  # median |z_det - z_gt|
        "depth_error_rel": med(np.abs(e[:, 0]) / e[:, 6]),  # median |z_det - z_gt| / z_gt
        "depth_bias_m": float(e[:, 0].mean()) if len(e) else None,  # mean z_det - z_gt: > 0 is too far
        "center_error_bev_m": med(e[:, 1]),  # median top-view distance of the centres
        "orientation_error_deg": med(np.degrees(e[:, 2])),  # median |rotation_y error|
        "orientation_flipped": float((e[:, 2] > np.pi / 2).mean()) if len(e) else None,  # share off by > 90 deg
        "size_error_m": {k: med(e[:, 3 + i]) for i, k in enumerate(("l", "h", "w"))},  # median |error|
    }


def error_breakdown(gt: Sequence[Boxes], dt: Sequence[Boxes], classes: Sequence[str] = CLASSES,
                    bins: Sequence[float] = DISTANCE_BINS, iou_thresh: float = MATCH_IOU_2D) -> dict:
    """Depth, centre, orientation and size errors of matched boxes, per class, overall and by the ground
    truth's depth: where BEV / 3D AP is lost. Every ground truth of the class counts, at any difficulty;
    detections match it one to one in 2D (`match_2d`), so localisation is judged apart from the 3D overlap."""
    if len(gt) != len(dt):
        raise ValueError(f"{len(gt)} ground-truth frames but {len(dt)} detection frames; they must pair up")
    out: dict = {"match_iou_2d": iou_thresh, "classes": {}}
    for cls in classes:
        c = cls.lower()
        gt_z, errs = [], []
        for g, d in zip(gt, dt):
            g_c, d_c = g.select(np.flatnonzero(g.lower_names() == c)), d.select(np.flatnonzero(d.lower_names() == c))
            gt_z.append(g_c.center[:, 2])
            errs.append(_pair_errors(g_c, d_c, match_2d(g_c, d_c, iou_thresh)))
        z = np.concatenate(gt_z) if gt_z else np.zeros(0)
        err = np.concatenate(errs) if errs else np.zeros((0, 7))
        out["classes"][cls] = {
            "all": _error_stats(z, err, -math.inf, math.inf),
            "by_distance": [_error_stats(z, err, lo, hi) for lo, hi in zip(bins[:-1], bins[1:])],
        }
    return out
