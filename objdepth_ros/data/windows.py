"""Training windows (t-1, t, t+1) from bags: resizing, static-camera skipping, augmentation, frame cache.

A bag is decoded once into a `FrameStore` (arrays at the network input size, in memory or memory-mapped
from a `.npy` cache folder), so an epoch never re-decodes PNGs. `WindowDataset` serves windows with
intrinsics, instance masks, ground-truth boxes and depth, augmented as in the paper (Sec. IV-A):

- horizontal flip (p 0.5) of every frame of a window, with intrinsics, instance masks, depth and boxes
  mirrored to match (see `flip_intrinsics`, `flip_box`, `mirror_pose` for the conventions);
- colour jitter (brightness, contrast, saturation +-0.2, hue +-0.1; Monodepth2 applies it with p 0.5),
  the same parameters for all frames of a window. Networks see `color_aug`, losses use `color`.
- ObjectNet never sees a flipped or colour-jittered image (it was pretrained on neither):
  `object_net_inputs` un-flips `color` and gives the unflipped intrinsics; its detections are mirrored
  with `mirror_pose` / `flip_boxes2d` to match the flipped view.

Augmentation is deterministic: item `v` draws from `numpy.random.default_rng([seed, v])`, and the sampler
encodes the epoch in `v` (`v = epoch * len(windows) + window`), so results do not depend on workers,
ranks or resumption.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import struct
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset, Sampler
from tqdm import tqdm

from ..config_io import dataclass_from_dict
from ..geometry.angles import wrap_angle
from ..geometry.camera import scale_intrinsics
from .frame import Frame, ObjectBox

CACHE_VERSION = 1
GREY = np.array([0.299, 0.587, 0.114], dtype=np.float32)  # ITU-R 601 luma, as torchvision's grayscale


@dataclass
class WindowConfig:
    """Which windows a bag yields and at what size (config key `data`)."""

    size: tuple[int, int] = (640, 192)  # network input (width, height)
    frame_step: int = 1  # window = (t - step, t, t + step)
    min_translation: float = 0.05  # m; with GT odometry: both neighbours at least this far from frame t
    min_image_change: float = 0.01  # without odometry: mean |grey difference| in [0, 1] to both neighbours
    max_gap: float = 1.5  # no window spans a stamp gap above this many median frame intervals
    cache_dir: str | None = None  # None: decoded frames in memory; else a .npy cache folder (memory-mapped)
    max_memory_mb: float = 4096  # without cache_dir: refuse to hold more decoded frames than this in memory

    @classmethod
    def from_dict(cls, d: dict | None) -> WindowConfig:
        return dataclass_from_dict(cls, d, where="data")


@dataclass
class AugmentConfig:
    """Paper Sec. IV-A augmentation (config key `augment`); `enabled: false` for validation."""

    enabled: bool = True
    flip_p: float = 0.5
    color_p: float = 0.5
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.1  # fraction of the hue circle

    @classmethod
    def from_dict(cls, d: dict | None) -> AugmentConfig:
        return dataclass_from_dict(cls, d, where="augment")


# ----------------------------------------------------------------------------------------------------------
# Flip conventions. Pixel index i has its centre at coordinate i (the convention of K in OpenCV and ROS), so
# mirroring maps u -> W - 1 - u. A point (X, Y, Z) seen in the mirrored image is (-X, Y, Z), hence
# fx (-X)/Z + cx' = W - 1 - (fx X/Z + cx) gives cx' = W - 1 - cx.
# ----------------------------------------------------------------------------------------------------------


def flip_intrinsics(K: np.ndarray | torch.Tensor, width: int):
    """Intrinsics of the horizontally mirrored image: cx -> W - 1 - cx (pixel centres at integers)."""
    K2 = K.clone() if isinstance(K, torch.Tensor) else np.array(K, dtype=np.float64)
    K2[..., 0, 2] = (width - 1) - K[..., 0, 2]
    return K2


def flip_boxes2d(box2d: np.ndarray | torch.Tensor, width: int):
    """(left, top, right, bottom) boxes (..., 4) of the mirrored image: left' = W-1-right, right' = W-1-left."""
    if isinstance(box2d, torch.Tensor):
        return torch.stack([(width - 1) - box2d[..., 2], box2d[..., 1], (width - 1) - box2d[..., 0], box2d[..., 3]], -1)
    b = np.asarray(box2d, dtype=np.float64)
    return np.stack([(width - 1) - b[..., 2], b[..., 1], (width - 1) - b[..., 0], b[..., 3]], -1)


def mirror_pose(L: np.ndarray | torch.Tensor):
    """Object pose (..., 4, 4) in the mirrored camera: M L N with M = diag(-1,1,1,1), N = diag(1,1,-1,1).

    For L = [R_y(ry) | c] this is [R_y(pi - ry) | (-cx, cy, cz)]: heading mirrored, same box (a cuboid is
    symmetric under N). Because N is the same for every frame, pose changes mirror exactly:
    mirror(L_s) mirror(L_t)^-1 = M L_s L_t^-1 M, which is what warping the mirrored images needs.
    Differentiable on tensors (used on ObjectNet detections).
    """
    if isinstance(L, torch.Tensor):
        m = torch.tensor([-1.0, 1.0, 1.0, 1.0], dtype=L.dtype, device=L.device)
        n = torch.tensor([1.0, 1.0, -1.0, 1.0], dtype=L.dtype, device=L.device)
    else:
        L = np.asarray(L, dtype=np.float64)
        m, n = np.array([-1.0, 1.0, 1.0, 1.0]), np.array([1.0, 1.0, -1.0, 1.0])
    return m[:, None] * L * n[None, :]


def flip_box(box: ObjectBox, width: int) -> ObjectBox:
    """ObjectBox in the mirrored image: x -> -x, rotation_y -> pi - rotation_y (wrapped), 2D box mirrored."""
    center = np.array(box.center, dtype=np.float64) * [-1.0, 1.0, 1.0]
    return replace(
        box,
        center=center,
        rotation_y=float(wrap_angle(np.pi - box.rotation_y)),
        box2d=flip_boxes2d(box.box2d, width),
    )


# ----------------------------------------------------------------------------------------------------------
# Colour jitter (torchvision's definitions, applied in the fixed order brightness, contrast, saturation, hue).
# ----------------------------------------------------------------------------------------------------------


@dataclass
class JitterParams:
    """Factors drawn once per window: brightness/contrast/saturation multipliers, hue shift (turns)."""

    brightness: float = 1.0
    contrast: float = 1.0
    saturation: float = 1.0
    hue: float = 0.0

    @classmethod
    def sample(cls, rng: np.random.Generator, cfg: AugmentConfig) -> JitterParams:
        u = rng.uniform(-1.0, 1.0, size=4)
        return cls(1 + cfg.brightness * u[0], 1 + cfg.contrast * u[1], 1 + cfg.saturation * u[2], cfg.hue * u[3])


def color_jitter(image: np.ndarray, p: JitterParams) -> np.ndarray:
    """Jitter an (H, W, 3) float32 RGB image in [0, 1]; each step clips to [0, 1] like torchvision."""
    img = np.clip(image * p.brightness, 0.0, 1.0)
    mean = float((img @ GREY).mean())
    img = np.clip(p.contrast * img + (1 - p.contrast) * mean, 0.0, 1.0)
    grey = (img @ GREY)[..., None]
    img = np.clip(p.saturation * img + (1 - p.saturation) * grey, 0.0, 1.0).astype(np.float32)
    if p.hue != 0.0:
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)  # float32: H in degrees [0, 360)
        hsv[..., 0] = (hsv[..., 0] + 360.0 * p.hue) % 360.0
        img = np.clip(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB), 0.0, 1.0)
    return img.astype(np.float32)


# ----------------------------------------------------------------------------------------------------------
# Decoded-frame store (one per bag).
# ----------------------------------------------------------------------------------------------------------


def _resize(a: np.ndarray, size: tuple[int, int], nearest: bool) -> np.ndarray:
    if (a.shape[1], a.shape[0]) == tuple(size):
        return a
    interp = cv2.INTER_AREA if a.shape[1] > size[0] else cv2.INTER_LINEAR
    if nearest:
        interp = cv2.INTER_NEAREST
    return cv2.resize(a, size, interpolation=interp)


def _scale_box(box: ObjectBox, sx: float, sy: float) -> ObjectBox:
    return replace(box, box2d=np.asarray(box.box2d, dtype=np.float64) * [sx, sy, sx, sy])


class _Sink:
    """Per-frame arrays of one field: kept in a list, or appended to a .npy file whose header is written last.

    A field missing in any frame after the first is dropped (`finish` returns None), like a field missing
    from the first frame, so every array of a store covers every frame.
    """

    HEADER = 256  # bytes reserved for the .npy header (a multiple of 64, as the format asks)

    def __init__(self, name: str, dtype, path: Path | None):
        self.name, self.dtype, self.path = name, np.dtype(dtype), path
        self.items: list[np.ndarray] = []
        self.shape: tuple[int, ...] | None = None
        self.count, self.bytes, self.broken = 0, 0, False
        self.fh = None
        if path is not None:
            self.fh = open(path, "wb")  # noqa: SIM115 - closed by close() / finish()
            self.fh.write(b"\0" * self.HEADER)

    def append(self, a: np.ndarray | None) -> None:
        if a is None or self.broken:
            self.broken = True
            return
        a = np.ascontiguousarray(a, dtype=self.dtype)
        if self.shape is None:
            self.shape = a.shape
        elif a.shape != self.shape:
            raise ValueError(f"frame {self.count}: {self.name} has shape {a.shape}, earlier frames {self.shape}")
        if self.fh is not None:
            self.fh.write(a.tobytes())
        else:
            self.items.append(a)
        self.count += 1
        self.bytes += a.nbytes

    def finish(self) -> np.ndarray | None:
        """The stacked array (in memory), or None once the .npy file is complete (or the field dropped)."""
        if self.broken:
            self.close()
            if self.path is not None:
                self.path.unlink(missing_ok=True)
            return None
        if self.fh is None:
            return np.stack(self.items)
        header = {"descr": np.lib.format.dtype_to_descr(self.dtype), "fortran_order": False,
                  "shape": (self.count, *self.shape)}
        text = repr(header).encode("latin1")
        text += b" " * (self.HEADER - 10 - len(text) - 1) + b"\n"
        self.fh.seek(0)
        self.fh.write(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(text)) + text)
        self.close()
        return None

    def close(self) -> None:
        if self.fh is not None:
            self.fh.close()
            self.fh = None


@dataclass
class FrameStore:
    """One bag's frames at the network size: arrays indexed by frame, plus per-frame object lists."""

    images: np.ndarray  # (N, H, W, 3) uint8 RGB
    K: np.ndarray  # (N, 3, 3) float64, scaled to the network size
    stamps: np.ndarray  # (N,) int64 ns
    instances: np.ndarray | None  # (N, H, W) uint16 track ids
    depth: np.ndarray | None  # (N, H, W) float32 metres, NaN unknown
    poses: np.ndarray | None  # (N, 4, 4) T_odom_camera
    objects: list[list[ObjectBox]] | None  # 2D boxes scaled to the network size
    source: str = ""

    def __len__(self) -> int:
        return len(self.stamps)

    @classmethod
    def from_frames(
        cls,
        frames: Iterable[Frame],
        size: tuple[int, int],
        source: str = "",
        folder: str | Path | None = None,
        max_memory_mb: float | None = None,
    ) -> FrameStore:
        """Decode and resize every frame once; fields a frame lacks are None for the whole store.

        With `folder`, the big arrays stream into a .npy cache folder (written atomically, then opened
        memory-mapped), so memory stays flat at any bag length. Without it they stay in memory, up to
        `max_memory_mb` (beyond that a ValueError says to set data.cache_dir).
        """
        W, H = size
        tmp = None
        if folder is not None:
            folder = Path(folder)
            folder.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=folder.name + ".tmp", dir=folder.parent))
        sinks: dict[str, _Sink] = {}
        Ks, stamps, poses, objects = [], [], [], []
        n = 0
        try:
            for f in tqdm(frames, desc=f"decoding {Path(source).name or 'frames'}", unit="frame", leave=False):
                w0, h0 = f.size
                sx, sy = W / w0, H / h0
                inst = None if f.instances is None else _resize(f.instances, size, nearest=True)
                depth = None if f.depth is None else _resize(f.depth.astype(np.float32), size, nearest=True)
                big = {
                    "images": (_resize(np.ascontiguousarray(f.image), size, nearest=False), np.uint8),
                    "instances": (inst, np.uint16),
                    "depth": (depth, np.float32),
                }
                for name, (arr, dtype) in big.items():
                    if n == 0 and arr is not None:
                        sinks[name] = _Sink(name, dtype, None if tmp is None else tmp / f"{name}.npy")
                    if name in sinks:
                        sinks[name].append(arr)
                used = sum(sk.bytes for sk in sinks.values()) / 2**20
                if tmp is None and max_memory_mb is not None and used > max_memory_mb:
                    raise ValueError(
                        f"{source or 'frames'}: decoded frames exceed data.max_memory_mb = {max_memory_mb:g} MB "
                        f"after {n + 1} frames; set data.cache_dir to stream them into a memory-mapped cache"
                    )
                Ks.append(scale_intrinsics(f.K, sx, sy))
                stamps.append(int(f.stamp_ns))
                poses.append(f.T_odom_camera)
                objects.append(None if f.objects is None else [_scale_box(b, sx, sy) for b in f.objects])
                n += 1
            if n == 0:
                raise ValueError(f"{source or 'frame source'} holds no frames; a training window needs at least 3")
            arrays = {name: sk.finish() for name, sk in sinks.items()}
            small = {
                "K": np.stack(Ks).astype(np.float64),
                "stamps": np.asarray(stamps, dtype=np.int64),
                "poses": None if any(p is None for p in poses) else np.stack(poses).astype(np.float64),
            }
            objs = None if any(o is None for o in objects) else objects
            if tmp is None:
                return cls(images=arrays["images"], instances=arrays.get("instances"), depth=arrays.get("depth"),
                           objects=objs, source=source, **small)
            for name, a in small.items():
                if a is not None:
                    np.save(tmp / f"{name}.npy", a)
            with open(tmp / "objects.pkl", "wb") as fh:
                pickle.dump({"objects": objs, "source": source}, fh)
            try:
                os.replace(tmp, folder)
            except OSError:  # another process filled the cache first: keep theirs
                shutil.rmtree(tmp, ignore_errors=True)
            tmp = None
            return cls.load(folder)
        finally:
            for sk in sinks.values():
                sk.close()
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)

    # -- .npy cache folder ------------------------------------------------------------------------------

    _ARRAYS = ("images", "K", "stamps", "instances", "depth", "poses")

    @classmethod
    def load(cls, folder: Path) -> FrameStore:
        """Open a cache folder; the big arrays are memory-mapped, so the OS page cache bounds memory."""
        folder = Path(folder)
        arrays = {}
        for name in cls._ARRAYS:
            p = folder / f"{name}.npy"
            arrays[name] = np.load(p, mmap_mode="r") if p.exists() else None
        with open(folder / "objects.pkl", "rb") as fh:
            meta = pickle.load(fh)
        return cls(objects=meta["objects"], source=meta["source"], **arrays)


def _bag_fingerprint(path: Path) -> list:
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    rows = []
    for p in files:
        st = p.stat()
        rows.append([str(p.relative_to(path)) if path.is_dir() else p.name, st.st_size, st.st_mtime_ns])
    return rows


def load_bag_store(
    path: str | Path, size: tuple[int, int], cache_dir: str | Path | None = None, max_memory_mb: float | None = None
) -> FrameStore:
    """Decode a bag into a FrameStore, reusing `cache_dir/<key>` when the bag and size are unchanged."""
    from .bag import read_frames

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"training bag {path} does not exist; give a rosbag2 folder or .mcap file")
    if cache_dir is None:
        return FrameStore.from_frames(read_frames(path), size, str(path), max_memory_mb=max_memory_mb)
    key_src = json.dumps([CACHE_VERSION, str(path.resolve()), list(size), _bag_fingerprint(path)])
    key = f"{path.name}-{size[0]}x{size[1]}-{hashlib.sha1(key_src.encode()).hexdigest()[:12]}"
    folder = Path(cache_dir) / key
    if (folder / "objects.pkl").exists():
        return FrameStore.load(folder)
    return FrameStore.from_frames(read_frames(path), size, str(path), folder=folder)


# ----------------------------------------------------------------------------------------------------------
# Windows.
# ----------------------------------------------------------------------------------------------------------


def _translation(Ta: np.ndarray, Tb: np.ndarray) -> float:
    return float(np.linalg.norm((np.linalg.inv(Ta) @ Tb)[:3, 3]))


def _grey_change(a: np.ndarray, b: np.ndarray) -> float:
    ga = (a.astype(np.float32) / 255.0) @ GREY
    gb = (b.astype(np.float32) / 255.0) @ GREY
    return float(np.abs(ga - gb).mean())


def select_windows(store: FrameStore, cfg: WindowConfig) -> tuple[np.ndarray, dict]:
    """Centre indices t of valid windows, and counts of why others were skipped.

    A window is skipped when it spans a stamp gap (dropped frames, bag joins) or when the camera stands
    still: with GT odometry, when either neighbour is closer than `min_translation` metres; without it,
    when the mean absolute grey-level change to either neighbour is below `min_image_change`.
    """
    n, s = len(store), cfg.frame_step
    skipped = {"gap": 0, "static": 0}
    if n < 2 * s + 1:
        return np.zeros(0, dtype=np.int64), skipped
    dt = np.diff(store.stamps)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        raise ValueError(
            f"{store.source or 'frames'}: stamps do not increase at frame {i + 1}; the frames must be in time order"
        )
    limit = cfg.max_gap * float(np.median(dt)) * s
    keep = []
    for t in range(s, n - s):
        if store.stamps[t] - store.stamps[t - s] > limit or store.stamps[t + s] - store.stamps[t] > limit:
            skipped["gap"] += 1
            continue
        if store.poses is not None:
            moved = min(_translation(store.poses[t], store.poses[t + d]) for d in (-s, s)) >= cfg.min_translation
        else:
            moved = min(_grey_change(store.images[t], store.images[t + d]) for d in (-s, s)) >= cfg.min_image_change
        if not moved:
            skipped["static"] += 1
            continue
        keep.append(t)
    return np.asarray(keep, dtype=np.int64), skipped


@dataclass
class WindowDataset(Dataset):
    """Windows of one or more frame stores; item `v` is window `v % len(self)` with augmentation seed v."""

    stores: list[FrameStore]
    config: WindowConfig = field(default_factory=WindowConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    seed: int = 0
    object_stores: list[FrameStore] | None = None  # the same frames at ObjectNet's own input size

    def __post_init__(self) -> None:
        if self.object_stores is not None and [len(s) for s in self.object_stores] != [len(s) for s in self.stores]:
            raise ValueError("object_stores must hold the same frames as stores (one store per bag)")
        self.index: list[tuple[int, int]] = []  # (store, centre frame)
        self.skipped = {"gap": 0, "static": 0}
        for si, store in enumerate(self.stores):
            centres, skipped = select_windows(store, self.config)
            self.index.extend((si, int(t)) for t in centres)
            for k, v in skipped.items():
                self.skipped[k] += v
        if not self.index:
            srcs = ", ".join(s.source or "?" for s in self.stores)
            raise ValueError(
                f"no training windows in {srcs}: every window was skipped ({self.skipped}); "
                "check that the camera moves (data.min_translation / data.min_image_change) and the bags hold 3+ frames"
            )

    @classmethod
    def from_bags(
        cls, bags: Sequence[str | Path], config: WindowConfig, augment: AugmentConfig | None = None, seed: int = 0
    ) -> WindowDataset:
        stores = [load_bag_store(b, config.size, config.cache_dir, config.max_memory_mb) for b in bags]
        return cls(stores, config, augment or AugmentConfig(), seed)

    def __len__(self) -> int:
        return len(self.index)

    @property
    def has_objects(self) -> bool:
        return all(s.objects is not None and s.instances is not None for s in self.stores)

    @property
    def has_depth(self) -> bool:
        return all(s.depth is not None for s in self.stores)

    def __getitem__(self, v: int) -> dict:
        si, t = self.index[int(v) % len(self.index)]
        store, s = self.stores[si], self.config.frame_step
        ids = (t - s, t, t + s)
        rng = np.random.default_rng([self.seed, int(v)])
        aug = self.augment
        flip = bool(aug.enabled and rng.random() < aug.flip_p)
        jitter = JitterParams.sample(rng, aug) if aug.enabled and rng.random() < aug.color_p else None

        color = np.stack([store.images[i] for i in ids]).astype(np.float32) / 255.0  # (3, H, W, 3)
        color_aug = np.stack([color_jitter(c, jitter) for c in color]) if jitter is not None else color
        W = color.shape[2]
        K = np.array(store.K[t], dtype=np.float64)
        item = {
            "index": int(v),
            "frames": torch.tensor([[si, i] for i in ids]),  # (3, 2) store and frame index of each frame
            "stamp_ns": int(store.stamps[t]),
            "flipped": flip,
            "K_unflipped": torch.from_numpy(K.astype(np.float32)),
        }
        if flip:
            color, color_aug, K = color[:, :, ::-1], color_aug[:, :, ::-1], flip_intrinsics(K, W)
        item["color"] = torch.from_numpy(np.ascontiguousarray(color.transpose(0, 3, 1, 2)))
        item["color_aug"] = torch.from_numpy(np.ascontiguousarray(color_aug.transpose(0, 3, 1, 2)))
        item["K"] = torch.from_numpy(K.astype(np.float32))
        if store.instances is not None:
            inst = np.stack([store.instances[i] for i in ids]).astype(np.int64)
            item["instances"] = torch.from_numpy(np.ascontiguousarray(inst[:, :, ::-1] if flip else inst))
        if store.depth is not None:
            d = np.array(store.depth[t], dtype=np.float32)
            item["depth"] = torch.from_numpy(np.ascontiguousarray(d[:, ::-1] if flip else d))
        if store.poses is not None:
            # GT relative camera motion T_t->s for s = t-1, t+1 (mirrored with the image: M T M).
            Ts = [np.linalg.inv(store.poses[i]) @ store.poses[t] for i in (ids[0], ids[2])]
            M = np.diag([-1.0, 1.0, 1.0, 1.0])
            item["T_gt"] = torch.from_numpy(np.stack([M @ T @ M if flip else T for T in Ts]).astype(np.float32))
        if store.objects is not None:
            frames = [store.objects[i] for i in ids]
            item["boxes"] = [[flip_box(b, W) if flip else b for b in boxes] for boxes in frames]
        if self.object_stores is not None:  # unflipped, not jittered: what ObjectNet was pretrained on
            big = np.stack([self.object_stores[si].images[i] for i in ids]).astype(np.float32) / 255.0
            item["color_objects"] = torch.from_numpy(np.ascontiguousarray(big.transpose(0, 3, 1, 2)))
        return item


@dataclass
class FrameDataset(Dataset):
    """Single frames with their boxes (ObjectNet pretraining); item `v` is frame `v % len(self)`.

    Mirrored with probability `flip_p` (M3D-RPN's augmentation), boxes and K mirrored to match; drawn from
    `default_rng([seed, v])` like the windows. Frames without an object list are left out.
    """

    stores: list[FrameStore]
    flip_p: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        self.index = [(si, i) for si, s in enumerate(self.stores) if s.objects is not None for i in range(len(s))]
        if not self.index:
            srcs = ", ".join(s.source or "?" for s in self.stores)
            raise ValueError(f"no frame of {srcs} has ground-truth objects (/gt/objects); ObjectNet needs labels")

    def __len__(self) -> int:
        return len(self.index)

    def samples(self) -> list[tuple[list[ObjectBox], np.ndarray, tuple[int, int]]]:
        """(objects, K, (width, height)) of every frame, unflipped: what anchor fitting takes."""
        out = []
        for si, i in self.index:
            s = self.stores[si]
            out.append((s.objects[i], np.asarray(s.K[i]), (s.images.shape[2], s.images.shape[1])))
        return out

    def __getitem__(self, v: int) -> dict:
        si, i = self.index[int(v) % len(self.index)]
        s = self.stores[si]
        flip = bool(np.random.default_rng([self.seed, int(v)]).random() < self.flip_p)
        image = np.asarray(s.images[i], dtype=np.float32) / 255.0
        K = np.array(s.K[i], dtype=np.float64)
        boxes = list(s.objects[i])
        W = image.shape[1]
        if flip:
            image, K, boxes = image[:, ::-1], flip_intrinsics(K, W), [flip_box(b, W) for b in boxes]
        return {
            "index": int(v),
            "flipped": flip,
            "image": torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))),
            "K": torch.from_numpy(K.astype(np.float32)),
            "boxes": boxes,
        }


def collate_windows(items: list[dict]) -> dict:
    """Stack window items into a batch; box lists are kept as lists (`boxes`) for per-frame use."""
    batch: dict = {}
    for key in items[0]:
        vals = [it[key] for it in items]
        if isinstance(vals[0], torch.Tensor):
            batch[key] = torch.stack(vals)
        elif key == "boxes":
            batch[key] = vals
        else:
            batch[key] = torch.as_tensor(vals)
    return batch


def object_net_inputs(batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """ObjectNet's view of a batch: `color` (not jittered) un-flipped (B, 3, 3, H, W) and the unflipped K.

    With `color_objects` (the frames decoded at ObjectNet's own input size) those are returned instead,
    sharper than `color` resized; K stays that of `color` (detections are decoded into its pixels)."""
    if "color_objects" in batch:
        return batch["color_objects"], batch["K_unflipped"]
    images = batch["color"]
    flipped = batch["flipped"].view(-1, 1, 1, 1, 1)
    return torch.where(flipped, images.flip(-1), images), batch["K_unflipped"]


# ----------------------------------------------------------------------------------------------------------
# Step-indexed sampling (shared by single-process and DDP training, exact on resume).
# ----------------------------------------------------------------------------------------------------------


class StepSampler(Sampler[list[int]]):
    """Batches of virtual indices for `steps` optimisation steps starting at `start_step`.

    Epoch e is `default_rng([seed, e]).permutation(n)`, cut into `steps_per_epoch = n // global_batch`
    global batches (the remainder is dropped); rank r of `world` takes its contiguous `global_batch/world`
    slice. The batch of step k depends only on (seed, k), so resuming at step k and running on any number
    of ranks with the same global batch see the same windows.
    """

    def __init__(self, n: int, global_batch: int, steps: int, seed: int = 0, start_step: int = 0,
                 rank: int = 0, world: int = 1) -> None:
        if global_batch % world:
            raise ValueError(
                f"global batch {global_batch} is not divisible by the {world} processes; change train.batch_size"
            )
        if n < global_batch:
            raise ValueError(
                f"only {n} training windows for a batch of {global_batch}; add data or lower train.batch_size"
            )
        self.n, self.global_batch, self.steps, self.seed = n, global_batch, steps, seed
        self.start_step, self.rank, self.world = start_step, rank, world
        self.steps_per_epoch = n // global_batch

    def __len__(self) -> int:
        return max(0, self.steps - self.start_step)

    def batch_for_step(self, step: int) -> list[int]:
        epoch, k = divmod(step, self.steps_per_epoch)
        perm = np.random.default_rng([self.seed, epoch]).permutation(self.n)
        g = perm[k * self.global_batch : (k + 1) * self.global_batch]
        local = self.global_batch // self.world
        return [int(epoch * self.n + i) for i in g[self.rank * local : (self.rank + 1) * local]]

    def __iter__(self) -> Iterator[list[int]]:
        for step in range(self.start_step, self.steps):
            yield self.batch_for_step(step)

