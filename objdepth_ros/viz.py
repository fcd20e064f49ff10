"""Pictures of depth, cuboids and ego-motion: per-frame panels, contact sheets and videos of a bag.

The drawing functions are pure (arrays in, RGB uint8 arrays out) so tests can check pixels; the depth
colouring is the runtime's `colorize_depth` (the same image the node publishes on ~/depth/colormap).
`visualize_bag` streams a prediction bag (optionally paired by stamp with a ground-truth bag) or a plain
ground-truth bag and writes one PNG panel per frame, a contact sheet and optionally an MP4.
"""

from __future__ import annotations

import os
import shutil
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from matplotlib import colormaps
from tqdm import tqdm

from .atomic import write_bytes
from .data.bag import BagSchemaError, read_frames, read_predictions
from .data.frame import Frame, ObjectBox, Prediction
from .data.schema import prediction_topic
from .evaluation.depth import MAX_DEPTH, MIN_DEPTH, evaluation_mask, resize_depth
from .geometry.camera import scale_intrinsics
from .geometry.cuboid import BOX_EDGES, box_corners
from .runtime.perception import colorize_depth

# Colours are RGB. Classes keep fixed colours so a video reads the same from frame to frame.
CLASS_COLOURS: dict[str, tuple[int, int, int]] = {
    "Car": (255, 140, 0),
    "Van": (255, 215, 0),
    "Truck": (200, 90, 255),
    "Pedestrian": (0, 190, 255),
    "Person_sitting": (0, 120, 255),
    "Cyclist": (60, 220, 60),
    "Tram": (255, 90, 160),
    "Misc": (170, 170, 170),
}
GT_COLOUR = (255, 255, 255)  # ground-truth boxes when predictions are drawn too
PRED_PATH_COLOUR = (0, 230, 230)
GT_PATH_COLOUR = (235, 235, 235)
BAND = 16  # caption strip above each tile, pixels
FONT = cv2.FONT_HERSHEY_SIMPLEX
NEAR_PLANE = 0.1  # metres: cuboid edges are clipped to z >= this before projection
MAX_TILE_WIDTH = 960  # larger images are shrunk for the panels
MIN_LABEL_HEIGHT = 14  # pixels: boxes drawn smaller than this get no label


def class_colour(name: str) -> tuple[int, int, int]:
    """Fixed RGB colour of a class; unknown classes get a stable colour from a hash of the name."""
    if name in CLASS_COLOURS:
        return CLASS_COLOURS[name]
    h = zlib.crc32(name.encode())
    return (80 + h % 176, 80 + (h >> 8) % 176, 80 + (h >> 16) % 176)


def object_label(obj: ObjectBox) -> str:
    """Label text: track id, then moving/static where the motion is known."""
    motion = {True: " moving", False: " static"}.get(obj.moving, "")
    return f"{obj.track_id}{motion}"


# ------------------------------------------------------------------------------------------ drawing


def _put_text(img: np.ndarray, text: str, org: tuple[int, int], colour=(255, 255, 255), scale: float = 0.38,
              background: tuple[int, int, int] | None = None) -> None:
    """Text with its baseline at `org`, on a filled background box when `background` is given."""
    (tw, th), base = cv2.getTextSize(text, FONT, scale, 1)
    x, y = int(org[0]), int(org[1])
    if background is not None:
        cv2.rectangle(img, (x - 1, y - th - 2), (x + tw + 1, y + base - 1), background, -1)
    cv2.putText(img, text, (x, y), FONT, scale, colour, 1, cv2.LINE_AA)


def _line(img: np.ndarray, a: np.ndarray, b: np.ndarray, colour, thickness: int) -> None:
    """Sub-pixel line between pixel positions a and b, clipped to the image (no int overflow far away)."""
    h, w = img.shape[:2]
    pad = 4 * thickness
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        return
    a = np.clip(a, -1e5, 1e5)
    b = np.clip(b, -1e5, 1e5)
    ok, p, q = cv2.clipLine((-pad, -pad, w + 2 * pad, h + 2 * pad),
                            (int(round(a[0])), int(round(a[1]))), (int(round(b[0])), int(round(b[1]))))
    if not ok:
        return
    if abs(a[0]) < 4 * w and abs(a[1]) < 4 * h and abs(b[0]) < 4 * w and abs(b[1]) < 4 * h:
        s = 16  # 4 fractional bits keep the corners where they project
        cv2.line(img, (int(round(a[0] * s)), int(round(a[1] * s))), (int(round(b[0] * s)), int(round(b[1] * s))),
                 colour, thickness, cv2.LINE_8, shift=4)
    else:
        cv2.line(img, p, q, colour, thickness, cv2.LINE_8)


def _clip_edge(p: np.ndarray, q: np.ndarray, near: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The part of the 3D segment p-q in front of the plane z = near, or None."""
    if p[2] < near and q[2] < near:
        return None
    if p[2] < near or q[2] < near:
        t = (near - p[2]) / (q[2] - p[2])
        cut = p + t * (q - p)
        return (cut, q) if p[2] < near else (p, cut)
    return p, q


def _project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    cam = points @ np.asarray(K, dtype=np.float64).T
    return cam[..., :2] / cam[..., 2:3]


def draw_cuboids(image: np.ndarray, objects: Sequence[ObjectBox], K: np.ndarray, *,
                 colour: tuple[int, int, int] | None = None, thickness: int = 2, labels: bool = True) -> np.ndarray:
    """A copy of `image` (H, W, 3) uint8 RGB with the 12 edges of each cuboid projected by K.

    Colour by class unless `colour` is given; the front face (+x, the length axis) carries a cross; the label
    (track id, moving/static) sits above the box. Edges behind the camera are clipped at z = 0.1 m.
    """
    out = np.ascontiguousarray(np.array(image, dtype=np.uint8, copy=True))
    for obj in objects:
        corners = box_corners(obj.center, obj.size, obj.rotation_y)
        c = colour or class_colour(obj.class_name)
        drawn = []
        front = [(0, 5), (1, 4)]
        for k, (i, j) in enumerate([*BOX_EDGES.tolist(), *front]):
            seg = _clip_edge(corners[i], corners[j], NEAR_PLANE)
            if seg is None:
                continue
            uv = _project(np.stack(seg), K)
            _line(out, uv[0], uv[1], c, thickness if k < len(BOX_EDGES) else 1)
            drawn.append(uv)
        if labels and drawn:
            uv = np.concatenate(drawn)
            left, top = float(uv[:, 0].min()), float(uv[:, 1].min())
            h, w = out.shape[:2]
            tall = uv[:, 1].max() - top >= MIN_LABEL_HEIGHT  # far-away boxes stay unlabelled (clutter)
            if tall and -w < left < w and 0 < top < h + 8:
                _put_text(out, object_label(obj), (max(left, 0), top - 3), c, background=(0, 0, 0))
    return out


def depth_error(pred: np.ndarray, gt: np.ndarray, min_depth: float = MIN_DEPTH,
                max_depth: float = MAX_DEPTH) -> tuple[np.ndarray, float | None]:
    """Signed relative error (pred - gt) / gt at the ground truth's resolution (NaN where gt is invalid)
    and its mean absolute value (the per-image abs rel, no crop, no scaling; None without valid pixels).

    The prediction is resized and clamped as the depth evaluation does (evaluation.depth).
    """
    gt = np.asarray(gt, dtype=np.float32)
    pred = np.clip(resize_depth(pred, *gt.shape[:2]), min_depth, max_depth)
    valid = evaluation_mask(gt, crop=False, min_depth=min_depth, max_depth=max_depth) & np.isfinite(pred)
    rel = np.full(gt.shape, np.nan, np.float32)
    rel[valid] = (pred[valid] - gt[valid]) / gt[valid]
    return rel, (float(np.abs(rel[valid]).mean()) if valid.any() else None)


_DIVERGING = (colormaps["RdBu_r"](np.linspace(0, 1, 256))[:, :3] * 255).astype(np.uint8)


def colorize_error(rel: np.ndarray, max_rel: float = 0.5) -> np.ndarray:
    """(H, W, 3) RGB of a signed relative error on a diverging map: blue = predicted too near, white = right,
    red = too far, saturating at +-max_rel; NaN (no ground truth) is black."""
    rel = np.asarray(rel, dtype=np.float32)
    valid = np.isfinite(rel)
    idx = np.clip((np.nan_to_num(rel) / max_rel + 1) / 2 * 255, 0, 255).round().astype(np.uint8)
    rgb = _DIVERGING[idx]
    rgb[~valid] = 0
    return rgb


def colour_bar(width: int, height: int, lut: np.ndarray) -> np.ndarray:
    """A horizontal (height, width, 3) strip of a 256-entry RGB lookup table, low values on the left."""
    idx = np.linspace(0, 255, max(width, 1)).round().astype(int)
    return np.repeat(lut[idx][None], max(height, 1), axis=0)


_MAGMA_LUT = colorize_depth(1.0 / np.linspace(1.0 / MAX_DEPTH, 1.0, 256, dtype=np.float32)[None], MAX_DEPTH)[0]


def _band(width: int, title: str, legend: tuple[np.ndarray, str, str] | None = None) -> np.ndarray:
    """Caption strip: title on the left, an optional colour bar (lut, low label, high label) on the right."""
    band = np.full((BAND, width, 3), 28, np.uint8)
    _put_text(band, title, (3, BAND - 4))
    if legend is not None:
        lut, lo, hi = legend
        (lw, _), _ = cv2.getTextSize(lo, FONT, 0.33, 1)
        (hw, _), _ = cv2.getTextSize(hi, FONT, 0.33, 1)
        bar_w = max(min(110, width // 4), 8)
        x1 = width - hw - 6
        x0 = x1 - bar_w - 4
        if x0 - lw - 4 > width // 3:
            band[3:BAND - 3, x0:x0 + bar_w] = colour_bar(bar_w, BAND - 6, lut)
            _put_text(band, lo, (x0 - lw - 3, BAND - 4), scale=0.33)
            _put_text(band, hi, (x1, BAND - 4), scale=0.33)
    return band


def _tile(img: np.ndarray, title: str, legend=None) -> np.ndarray:
    return np.concatenate([_band(img.shape[1], title, legend), img], 0)


def _fit(img: np.ndarray, width: int, height: int) -> np.ndarray:
    if img.shape[:2] == (height, width):
        return img
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_NEAREST)


def _relative_path(poses: Sequence[np.ndarray]) -> np.ndarray:
    """(N, 2) positions (x, z) of past camera poses in the newest camera's frame."""
    P = np.asarray(poses, dtype=np.float64)
    rel = np.linalg.inv(P[-1]) @ P
    return rel[:, [0, 2], 3]


@dataclass
class BevView:
    """Extent of the bird's-eye view in the current camera frame: x in [-lateral, lateral], z in [-back, forward]."""

    forward: float = 50.0
    back: float = 25.0
    lateral: float = 20.0
    grid: float = 10.0


def birds_eye_view(height: int, *, pred_objects: Sequence[ObjectBox] = (), gt_objects: Sequence[ObjectBox] = (),
                   pred_path: Sequence[np.ndarray] = (), gt_path: Sequence[np.ndarray] = (),
                   K: np.ndarray | None = None, image_width: int | None = None, view: BevView | None = None,
                   gt_colour: tuple[int, int, int] | None = GT_COLOUR) -> np.ndarray:
    """Top view (x right, z up the picture) around the camera: box footprints (predictions by class, ground
    truth thin in `gt_colour`, or by class when it is None), camera paths so far (T_odom_camera, newest last),
    the field of view when K is given; a dot marks moving objects."""
    view = view or BevView()
    ppm = height / (view.forward + view.back)
    width = max(int(round(2 * view.lateral * ppm)), 8)
    img = np.full((height, width, 3), 18, np.uint8)

    def px(xz: np.ndarray) -> np.ndarray:
        xz = np.asarray(xz, dtype=np.float64).reshape(-1, 2)
        return np.stack([(xz[:, 0] + view.lateral) * ppm, (view.forward - xz[:, 1]) * ppm], 1)

    for z in np.arange(-np.floor(view.back / view.grid) * view.grid, view.forward + 1e-9, view.grid):
        v = int(round(px([[0, z]])[0, 1]))
        cv2.line(img, (0, v), (width - 1, v), (45, 45, 45) if z else (80, 80, 80), 1)
        if z > 0:
            _put_text(img, f"{z:g} m", (2, v - 2), (120, 120, 120), 0.3)
    for x in np.arange(-np.floor(view.lateral / view.grid) * view.grid, view.lateral + 1e-9, view.grid):
        u = int(round(px([[x, 0]])[0, 0]))
        cv2.line(img, (u, 0), (u, height - 1), (45, 45, 45) if x else (80, 80, 80), 1)
    if K is not None and image_width is not None:
        for u in (0.0, image_width - 1.0):
            ray = (u - K[0, 2]) / K[0, 0]
            _line(img, px([[0, 0]])[0], px([[ray * view.forward, view.forward]])[0], (70, 70, 110), 1)
    for path, colour in ((gt_path, GT_PATH_COLOUR), (pred_path, PRED_PATH_COLOUR)):
        if len(path) >= 2:
            pts = px(_relative_path(path))
            for a, b in zip(pts[:-1], pts[1:]):
                _line(img, a, b, colour, 2)
    for objects, gt in ((gt_objects, True), (pred_objects, False)):
        for obj in objects:
            foot = px(box_corners(obj.center, obj.size, obj.rotation_y)[:4, [0, 2]])
            thin = gt and gt_colour is not None
            colour = gt_colour if thin else class_colour(obj.class_name)
            for i in range(4):
                _line(img, foot[i], foot[(i + 1) % 4], colour, 1 if thin else 2)
            if not thin and obj.moving:
                centre = foot.mean(0)
                cv2.circle(img, (int(round(centre[0])), int(round(centre[1]))), 2, colour, -1)
    legend = [(name, c) for name, c, path in (("gt path", GT_PATH_COLOUR, gt_path), ("pred path", PRED_PATH_COLOUR,
                                                                                     pred_path)) if len(path) >= 2]
    for k, (name, c) in enumerate(legend):
        _put_text(img, name, (3, height - 4 - 11 * k), c, 0.32)
    ego = px([[0, 0]])[0]
    tri = np.array([[ego[0], ego[1] - 6], [ego[0] - 4, ego[1] + 3], [ego[0] + 4, ego[1] + 3]], np.int32)
    cv2.fillPoly(img, [tri], (255, 60, 60))
    return img


# --------------------------------------------------------------------------------------------- panels


def render_panel(frame: Frame | None, pred: Prediction | None, *, pred_path: Sequence[np.ndarray] = (),
                 gt_path: Sequence[np.ndarray] = (), max_depth: float = MAX_DEPTH, max_rel: float = 0.5,
                 title: str = "", max_tile_width: int = MAX_TILE_WIDTH, view: BevView | None = None) -> np.ndarray:
    """One frame as a panel: image + cuboids, depth, error vs ground truth (when both depths exist) stacked on
    the left; the bird's-eye view on the right. Works with ground truth only, prediction only, or both.

    Ground-truth cuboids are drawn white when predictions are drawn too, in class colours otherwise.
    """
    if frame is None and pred is None:
        raise ValueError("render_panel needs a frame, a prediction or both")
    if frame is not None:
        base, K = frame.image, frame.K
    else:  # no camera image: draw the cuboids over the predicted depth
        base, K = colorize_depth(pred.depth, max_depth), pred.K
    h0, w0 = base.shape[:2]
    s = min(1.0, max_tile_width / w0)
    w, h = max(int(round(w0 * s)), 1), max(int(round(h0 * s)), 1)
    K = scale_intrinsics(K, w / w0, h / h0)
    base = np.asarray(base, np.uint8)
    if (w, h) != (w0, h0):
        base = cv2.resize(base, (w, h), interpolation=cv2.INTER_AREA)
    gt_objects = (frame.objects or []) if frame is not None else []
    pred_objects = pred.objects if pred is not None else []
    img = draw_cuboids(base, gt_objects, K, colour=GT_COLOUR if pred is not None else None,
                       thickness=1 if pred is not None else 2, labels=pred is None)
    img = draw_cuboids(img, pred_objects, K)
    what = "prediction" if pred is not None else "ground truth"
    tiles = [_tile(img, f"{title} image + cuboids ({what}{' + gt' if pred is not None and gt_objects else ''})")]
    gt_depth = frame.depth if frame is not None else None
    depth = pred.depth if pred is not None else gt_depth
    legend = (_MAGMA_LUT, "far", "near")
    if depth is not None:
        tiles.append(_tile(_fit(colorize_depth(depth, max_depth), w, h), f"depth ({what})", legend))
    if pred is not None and gt_depth is not None:
        rel, abs_rel = depth_error(pred.depth, gt_depth, max_depth=max_depth)
        label = f"abs rel {abs_rel:.3f}" if abs_rel is not None else "abs rel: no valid gt"
        pct = f"{max_rel * 100:.0f}%"
        tiles.append(_tile(_fit(colorize_error(rel, max_rel), w, h), f"error vs gt, {label}",
                           (_DIVERGING, f"-{pct}", f"+{pct}")))
    left = np.concatenate(tiles, 0)
    pred_odom = [] if pred is None or pred.T_odom_camera is None else list(pred_path)
    gt_odom = [] if frame is None or frame.T_odom_camera is None else list(gt_path)
    bev = birds_eye_view(left.shape[0] - BAND, pred_objects=pred_objects, gt_objects=gt_objects, pred_path=pred_odom,
                         gt_path=gt_odom, K=K, image_width=w, view=view,
                         gt_colour=GT_COLOUR if pred is not None else None)
    return np.concatenate([left, _tile(bev, "top view")], 1)


def contact_sheet(images: Sequence[np.ndarray], columns: int = 4, tile_width: int = 480,
                  labels: Sequence[str] | None = None, gap: int = 4) -> np.ndarray:
    """A grid of `images` (RGB uint8), each shrunk to `tile_width` (aspect of the first image), labelled."""
    if not images:
        raise ValueError("contact_sheet needs at least one image")
    h0, w0 = images[0].shape[:2]
    tw = min(tile_width, w0)
    th = max(int(round(h0 * tw / w0)), 1)
    columns = max(1, min(columns, len(images)))
    rows = -(-len(images) // columns)
    sheet = np.full((rows * (th + gap) + gap, columns * (tw + gap) + gap, 3), 255, np.uint8)
    for n, img in enumerate(images):
        r, c = divmod(n, columns)
        y, x = gap + r * (th + gap), gap + c * (tw + gap)
        sheet[y:y + th, x:x + tw] = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
        if labels is not None:
            _put_text(sheet, labels[n], (x + 3, y + th - 4), background=(0, 0, 0))
    return sheet


# ------------------------------------------------------------------------------------------- writing


def write_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an RGB image as PNG atomically (temporary file + os.replace)."""
    path = Path(path)
    ok, data = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise ValueError(f"could not encode an image of shape {rgb.shape} as PNG")
    write_bytes(path, data.tobytes())
    return path


class VideoWriter:
    """MP4 (mp4v) writer that appears at `path` only on a clean close; frames are resized to the first's size."""

    def __init__(self, path: str | Path, fps: float = 10.0):
        self.path = Path(path)
        self.fps = fps
        self.frames = 0
        self._size: tuple[int, int] | None = None
        self._writer = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")

    def write(self, rgb: np.ndarray) -> None:
        if self._writer is None:
            h, w = rgb.shape[:2]
            self._size = (w + w % 2, h + h % 2)  # the encoder wants even sizes
            self._writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, self._size)
            if not self._writer.isOpened():
                raise RuntimeError(f"OpenCV cannot write MP4 (mp4v) video to {self._tmp}; run without --video")
        self._writer.write(cv2.resize(rgb, self._size, interpolation=cv2.INTER_AREA)[..., ::-1].copy())
        self.frames += 1

    def close(self, keep: bool = True) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if keep and self.frames:
            os.replace(self._tmp, self.path)
        else:
            self._tmp.unlink(missing_ok=True)


@dataclass
class VizResult:
    """What `visualize_bag` wrote."""

    frames: list[Path] = field(default_factory=list)
    sheet: Path | None = None
    video: Path | None = None
    seen: int = 0  # frames read from the bag
    unpaired: int = 0  # predictions without a ground-truth frame of the same stamp


def _probe(iterator: Iterator, topic: str):
    """(first item, iterator) of a bag reader, or None when the bag lacks `topic` altogether."""
    try:
        first = next(iterator)
    except StopIteration:
        return None, iter(())
    except BagSchemaError as err:
        if err.topic == topic and "missing topic" in str(err):
            return None
        raise
    return first, iterator


def _chain(first, rest: Iterator) -> Iterator:
    if first is not None:
        yield first
    yield from rest


def _paired(preds: Iterator[Prediction], frames: Iterator[Frame] | None) -> Iterator[tuple[Frame | None, Prediction]]:
    """Merge-join predictions and frames on stamp (both in increasing stamp order, as bags are written)."""
    frame = next(frames, None) if frames is not None else None
    for pred in preds:
        while frame is not None and frame.stamp_ns < pred.stamp_ns:
            frame = next(frames, None)
        yield (frame if frame is not None and frame.stamp_ns == pred.stamp_ns else None), pred


def _clear_output(out: Path, overwrite: bool) -> None:
    frames_dir = out / "frames"
    old = sorted(frames_dir.glob("frame_*.png")) if frames_dir.is_dir() else []
    if old and not overwrite:
        raise FileExistsError(f"{frames_dir} already holds {len(old)} frames from an earlier run; "
                              "pass --overwrite to replace them or choose another --out")
    if old:
        shutil.rmtree(frames_dir)


def visualize_bag(bag: str | Path, out: str | Path, *, gt: str | Path | None = None, video: bool = False,
                  every: int = 1, sheet_size: int = 12, max_depth: float = MAX_DEPTH, fps: float = 10.0,
                  overwrite: bool = False, progress: bool = True) -> VizResult:
    """Render every `every`-th frame of `bag` into OUT/frames/frame_NNNNNN.png, OUT/contact_sheet.png and,
    with `video`, OUT/video.mp4.

    `bag` holds predictions (/objdepth/*) or is a plain ground-truth bag; `gt` adds ground truth (image,
    depth, boxes, odometry) paired by stamp. Without `gt`, a prediction bag's own camera images are used when
    it recorded them. Trajectories use every frame, also those not drawn.
    """
    if every < 1:
        raise ValueError(f"--every must be >= 1, got {every}")
    bag, out = Path(bag), Path(out)
    depth_topic = prediction_topic("depth").topic
    probed = _probe(read_predictions(bag), depth_topic)
    frames_src = gt if gt is not None else (bag if probed is not None else None)
    frames = None
    if frames_src is not None:
        frame_probe = _probe(read_frames(frames_src), "/camera/image_raw")
        if frame_probe is None and gt is not None:
            raise BagSchemaError(f"--gt {gt} has no camera image topic; give a ground-truth bag of the schema")
        frames = _chain(*frame_probe) if frame_probe is not None else None
    if probed is None:
        if frames_src is not None:
            raise BagSchemaError(f"{bag} holds no predictions ({depth_topic}), so --gt cannot pair with it; "
                                 "pass the ground-truth bag as BAG alone to view it")
        gt_probe = _probe(read_frames(bag), "/camera/image_raw")
        if gt_probe is None:
            raise BagSchemaError(f"{bag} has neither predictions ({depth_topic}) nor camera images "
                                 "(/camera/image_raw[/compressed]); nothing to draw")
        items: Iterator = ((f, None) for f in _chain(*gt_probe))
    else:
        items = _paired(_chain(*probed), frames)
    _clear_output(out, overwrite)
    result = VizResult()
    drawn: list[int] = []
    pred_path: list[np.ndarray] = []
    gt_path: list[np.ndarray] = []
    writer = VideoWriter(out / "video.mp4", fps / every) if video else None
    try:
        for n, (frame, pred) in enumerate(tqdm(items, desc=f"viz {bag.name}", unit="frame", disable=not progress)):
            result.seen += 1
            if pred is not None and frames is not None and frame is None:
                result.unpaired += 1
            if pred is not None and pred.T_odom_camera is not None:
                pred_path.append(pred.T_odom_camera)
            if frame is not None and frame.T_odom_camera is not None:
                gt_path.append(frame.T_odom_camera)
            if n % every:
                continue
            panel = render_panel(frame, pred, pred_path=pred_path, gt_path=gt_path, max_depth=max_depth,
                                 title=f"#{n}")
            result.frames.append(write_png(out / "frames" / f"frame_{n:06d}.png", panel))
            drawn.append(n)
            if writer is not None:
                writer.write(panel)
    except BaseException:
        if writer is not None:
            writer.close(keep=False)
        raise
    if writer is not None:
        writer.close()
        result.video = writer.path if writer.frames else None
    if drawn:  # the sheet reads its panels back from disk, so memory does not grow with the drive
        pick = np.unique(np.linspace(0, len(drawn) - 1, min(sheet_size, len(drawn))).round().astype(int))
        panels = [cv2.imread(str(result.frames[i]))[..., ::-1] for i in pick]
        sheet = contact_sheet(panels, labels=[f"#{drawn[i]}" for i in pick])
        result.sheet = write_png(out / "contact_sheet.png", sheet)
    return result
