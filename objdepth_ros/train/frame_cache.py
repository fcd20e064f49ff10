"""A bag decoded once into a `FrameStore`: arrays at the network input size, in memory or memory-mapped
from a `.npy` cache folder (keyed by the bag's fingerprint), so an epoch never re-decodes PNGs.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import struct
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..geometry.camera import scale_intrinsics
from ..records import Frame, ObjectBox

CACHE_VERSION = 1


# Decoded-frame store (one per bag).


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
    from ..bag.readers import read_frames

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
