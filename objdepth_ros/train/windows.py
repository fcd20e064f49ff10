"""Training windows (t-1, t, t+1) from bags: window selection (static-camera skipping), datasets, batches,
the step sampler. Frames come from the frame cache (`train.frame_cache`), augmentation is `train.augment`.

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

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from ..config_io import dataclass_from_dict
from ..records import ObjectBox
from .augment import GREY, AugmentConfig, JitterParams, color_jitter, crop_box, flip_box, flip_intrinsics
from .frame_cache import FrameStore, load_bag_store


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


# Windows.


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
        color_aug = np.stack([color_jitter(c, jitter, i) for i, c in enumerate(color)]) if jitter is not None else color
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
    `default_rng([seed, v])` like the windows. With `appearance` (an `AugmentConfig`; the pretraining key
    `pretrain.appearance`) the image also gets its colour jitter and camera appearance (sim-to-real), with
    probability `color_p`. With `crop_width` (`pretrain.crop_width`) each item is a random horizontal crop that
    wide, K's principal point and the boxes cut to match (`augment.crop_box`); boxes outside it are dropped.
    Frames without an object list are left out.
    """

    stores: list[FrameStore]
    flip_p: float = 0.5
    seed: int = 0
    appearance: AugmentConfig | None = None
    crop_width: int = 0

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
        rng = np.random.default_rng([self.seed, int(v)])
        flip = bool(rng.random() < self.flip_p)
        image = np.asarray(s.images[i], dtype=np.float32) / 255.0
        aug = self.appearance
        if aug is not None and aug.enabled and rng.random() < aug.color_p:
            image = color_jitter(image, JitterParams.sample(rng, aug))
        K = np.array(s.K[i], dtype=np.float64)
        boxes = list(s.objects[i])
        W = image.shape[1]
        if flip:
            image, K, boxes = image[:, ::-1], flip_intrinsics(K, W), [flip_box(b, W) for b in boxes]
        if self.crop_width:
            left = int(rng.integers(0, W - self.crop_width + 1))
            image = image[:, left : left + self.crop_width]
            K[0, 2] -= left
            boxes = [c for c in (crop_box(b, left, self.crop_width) for b in boxes) if c is not None]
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


# Step-indexed sampling (shared by single-process and DDP training, exact on resume).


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
