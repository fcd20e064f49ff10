"""Online self-supervised fine-tuning beside inference (node parameter `online_finetune.enabled`).

A background thread takes the newest 3-frame window of the live stream (offered by the inference worker
after each frame; older offers are replaced, never queued) and runs one step of the training loss on it:
the object-aware photometric loss with smoothness (selfsup.losses), the middle frame as target and its
two neighbours as sources, plus the scale loss (selfsup.motion) over the objects the runtime found static.
Objects come from the runtime's tracker (same track id = associated); live streams have no instance masks,
so an object's pixels are its 2D box (nearer boxes drawn over farther ones). ObjectNet is not trained here:
its poses are treated as given, as in the paper's depth-and-pose stage.

The inference model never waits: it picks verified weights up between frames (`take_weights`). A step is
verified when its loss is finite and below `divergence_ratio` times the running mean; otherwise the weights
roll back to the last verified ones and the optimizer restarts. Batch size is 1, so batch-norm layers keep
their statistics (eval mode) while the weights train. Checkpoints of the verified weights are written
atomically every `checkpoint_every_s`.

A loss that stays finite can still make the depth worse: on a crawling ego car among moving traffic the
photometric loss is best explained by holes and a drifting scale. So, with `holdout_every` > 0, every
n-th offered window is held back (never trained on) into a small bank, and every `validate_every` verified
steps the loss of the new weights on that bank is compared with the loss of the last validated weights on
the same windows: worse by more than `holdout_tolerance` (relative) rolls back to the validated weights.
Only validated weights then reach inference and the checkpoints, so the adapter cannot hand over weights
that do worse than the ones it started from on frames it has not trained on. A lower loss is not always a
better depth: on a crawling camera a flatter depth explains the frames well (measured on real KITTI frames:
docs/real-frames.md), so `min_spread_ratio` also rolls back weights whose depth on the held-back frames
varies less (std of log depth) than this fraction of the starting model's: a collapse guard that needs no
ground truth. Windows whose frames barely
change (`min_image_change`, mean absolute difference of the target to its sources, as training's windows
filter; here on the colour images, the mean of both neighbours) carry no depth signal and are skipped.
"""

from __future__ import annotations

import copy
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ..config_io import dataclass_from_dict
from ..model.checkpoint import save_checkpoint
from ..model.networks import Models
from ..selfsup.losses import photometric_loss
from ..selfsup.motion import scale_loss
from .parallel import set_own_threads

TRAINED = ("depth", "pose")
MAX_OBJECTS = 16


@dataclass
class AdapterConfig:
    """Online fine-tuning settings (node parameters `online_finetune.*`)."""

    enabled: bool = False
    lr: float = 1e-5  # Adam learning rate (the paper's fine-tuning rate)
    min_interval_s: float = 0.0  # at least this long between two steps (bounds the CPU share)
    swap_every: int = 1  # verified steps between two hand-overs of the weights to inference
    checkpoint_path: str = ""  # where checkpoints go; "" = no checkpoints
    checkpoint_every_s: float = 60.0
    divergence_ratio: float = 3.0  # a loss above this multiple of the running mean rolls back
    warmup_steps: int = 3  # steps before the divergence test applies (the running mean needs a few)
    holdout_every: int = 0  # every n-th offered window is held back for validation (0: no validation)
    holdout_windows: int = 8  # held-back windows kept (the newest)
    validate_every: int = 20  # verified steps between two validations on the held-back windows
    holdout_tolerance: float = 0.0  # new weights may be worse on them by at most this fraction
    min_image_change: float = 0.0  # skip windows whose target differs from its sources less (mean |diff|, 0..1)
    min_spread_ratio: float = 0.0  # roll back when the held-back depth spread falls below this x the start's
    threads: int = 1  # intra-op threads of the fine-tuning thread (0: torch's count); see start()
    nice: int = 0  # the fine-tuning thread's niceness, 0-19 (Linux, per thread): higher yields the CPU to inference

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> AdapterConfig:
        cfg = dataclass_from_dict(cls, data, where="online_finetune")
        if cfg.threads < 0:
            raise ValueError(f"online_finetune.threads must be >= 0 (0: torch's count), got {cfg.threads}")
        if not 0 <= cfg.nice <= 19:
            raise ValueError(f"online_finetune.nice must be in 0..19 (0: the node's own priority), got {cfg.nice}")
        if cfg.lr <= 0 or cfg.divergence_ratio <= 1 or cfg.swap_every < 1 or cfg.checkpoint_every_s <= 0:
            raise ValueError(
                "online_finetune needs lr > 0, divergence_ratio > 1, swap_every >= 1 and checkpoint_every_s > 0"
            )
        if cfg.holdout_every < 0 or cfg.holdout_every == 1 or cfg.holdout_windows < 1 or cfg.validate_every < 1 \
                or cfg.holdout_tolerance < 0 or cfg.min_image_change < 0 or not 0 <= cfg.min_spread_ratio <= 1:
            raise ValueError("online_finetune needs holdout_every 0 (off) or >= 2, holdout_windows >= 1, "
                             "validate_every >= 1, holdout_tolerance >= 0, min_image_change >= 0 and "
                             "min_spread_ratio in [0, 1]")
        return cfg


def lower_own_priority(nice: int) -> str | None:
    """Raise the calling thread's niceness by `nice` (Linux schedules threads one by one: setpriority on the
    thread id touches this thread only). With threads: 1 the fine-tuning's intra-op work runs on this thread
    itself, so all of it yields the CPU to inference. Lowering a priority needs no privilege. Returns why it
    could not be done (no per-thread priority on this platform, or refused), None when it was."""
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + nice))
    except (AttributeError, OSError) as err:
        return f"online_finetune.nice {nice} not applied ({err}); the fine-tuning thread keeps the node's priority"
    return None


@dataclass
class StepResult:
    loss: float
    accepted: bool  # False: rolled back
    seconds: float


def _freeze_batchnorm(module: nn.Module) -> None:
    for m in module.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            m.eval()


def _state(models: Models) -> dict[str, dict[str, torch.Tensor]]:
    return {name: {k: v.detach().clone() for k, v in getattr(models, name).state_dict().items()} for name in TRAINED}


def object_tensors(window: list, height: int, width: int) -> tuple[torch.Tensor, ...] | None:
    """L_t (1, N, 4, 4), L_s (1, S, N, 4, 4), object_valid (1, S, N), static (1, S, N), slot_map (1, H, W)
    for the middle frame of a 3-frame window, or None when no target object is seen in a source frame."""
    prev, target, nxt = window
    by_id = [{o.track_id: o for o in f.objects} for f in (prev, nxt)]
    objs = [o for o in target.objects if any(o.track_id in ids for ids in by_id)]
    objs = sorted(objs, key=lambda o: o.center[2])[:MAX_OBJECTS]
    if not objs:
        return None
    N = len(objs)
    L_t = torch.from_numpy(np.stack([o.pose() for o in objs])).float()[None]
    L_s = torch.eye(4).repeat(1, 2, N, 1, 1)
    valid = torch.zeros(1, 2, N, dtype=torch.bool)
    for j, ids in enumerate(by_id):
        for i, o in enumerate(objs):
            if o.track_id in ids:
                L_s[0, j, i] = torch.from_numpy(ids[o.track_id].pose()).float()
                valid[0, j, i] = True
    static = valid & torch.tensor([o.moving is False for o in objs])[None, None]
    sx, sy = width / target.size[0], height / target.size[1]
    slot = torch.zeros(1, height, width, dtype=torch.long)
    for i in range(N - 1, -1, -1):  # farthest first, so nearer boxes end on top
        left, top, right, bottom = objs[i].box2d
        c0, c1 = max(0, int(math.floor(left * sx))), min(width, int(math.ceil(right * sx)))
        r0, r1 = max(0, int(math.floor(top * sy))), min(height, int(math.ceil(bottom * sy)))
        slot[0, r0:r1, c0:c1] = i + 1
    return L_t, L_s, valid, static, slot


class OnlineAdapter:
    """Fine-tunes a copy of the inference networks on live windows (module docstring)."""

    def __init__(self, models: Models, config: AdapterConfig | None = None) -> None:
        self.config = config or AdapterConfig()
        self.models = copy.deepcopy(models).float()
        self.models.train()
        _freeze_batchnorm(self.models)
        for p in self.models.objects.parameters():
            p.requires_grad_(False)
        self._good = _state(self.models)
        self._optimizer = self._new_optimizer()
        self.steps = 0  # verified steps
        self.rollbacks = 0
        self.last_loss = math.nan
        self.mean_loss: float | None = None
        self.checkpoints = 0
        self.last_error: str | None = None
        self._lock = threading.Lock()
        self._offer: list | None = None
        self._wake = threading.Condition(self._lock)
        self._weights: dict | None = None
        self._since_swap = 0
        self._last_checkpoint = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.nice_error: str | None = None  # why online_finetune.nice could not be applied (start())
        self._offers = 0
        self.holdout: list[list] = []  # held-back windows, never trained on (holdout_every)
        self._validated = self._good  # the weights that last passed validation (the start: the given model)
        self._start = self._good  # the given model: the depth spread the collapse guard compares with
        self.holdout_spread: tuple[float, float] | None = None  # last validation: (start, new) std of log depth
        self.validations = 0
        self.validation_rollbacks = 0
        self.skipped_static = 0
        self.holdout_loss: tuple[float, float] | None = None  # last validation: (validated weights, new weights)

    def _new_optimizer(self) -> torch.optim.Optimizer:
        params = [p for name in TRAINED for p in getattr(self.models, name).parameters()]
        return torch.optim.Adam(params, lr=self.config.lr)

    # ------------------------------------------------------------------------------------------- steps

    def loss(self, window: list) -> torch.Tensor:
        """The full self-supervised loss on a 3-frame window (previous, target, next WindowFrames)."""
        prev, target, nxt = window
        x_t = target.image.float()
        _, _, H, W = x_t.shape
        disps = self.models.depth(x_t)
        depths = [self.models.depth.to_depth(d) for d in disps]
        T = torch.stack([
            self.models.pose.target_to_source(x_t, prev.image.float(), source_is_later=False),
            self.models.pose.target_to_source(x_t, nxt.image.float(), source_is_later=True),
        ], 1)
        sources = torch.stack([prev.image.float(), nxt.image.float()], 1)
        K = torch.from_numpy(target.K).float()[None]
        objects = object_tensors(window, H, W)
        if objects is None:
            return photometric_loss(x_t, sources, depths, K, T, disps=disps).total
        L_t, L_s, valid, static, slot = objects
        # as training (loss.object_warp: moving): parked cars take the camera's warp, movers their own
        total = photometric_loss(x_t, sources, depths, K, T, L_t, L_s, valid & ~static, slot, disps=disps).total
        return total + scale_loss(T, L_t[:, None].expand_as(L_s), L_s, static)

    @staticmethod
    def image_change(window: list) -> float:
        """Mean absolute difference of the target image to its two sources (images in [0, 1])."""
        prev, target, nxt = window
        x = target.image.float()
        return float(0.5 * ((x - prev.image.float()).abs().mean() + (x - nxt.image.float()).abs().mean()))

    def holdout_stats_of(self, state: dict[str, dict[str, torch.Tensor]]) -> tuple[float, float]:
        """(mean loss, mean std of log depth of the target frames) of the weights `state` over the held-back
        windows (no gradient; the current weights are restored)."""
        current = _state(self.models)
        for name in TRAINED:
            getattr(self.models, name).load_state_dict(state[name])
        try:
            with torch.no_grad():
                loss = float(np.mean([float(self.loss(w)) for w in self.holdout]))
                spread = float(np.mean([float(torch.log(self.models.depth.depth(w[1].image.float())).std())
                                        for w in self.holdout]))
            return loss, spread
        finally:
            for name in TRAINED:
                getattr(self.models, name).load_state_dict(current[name])

    def validate(self) -> bool:
        """Compare the current weights with the last validated ones on the held-back windows; keep the
        better (ties keep the new) unless its depth spread collapsed. True when the new weights passed."""
        reference, reference_spread = self.holdout_stats_of(self._validated)
        new, spread = self.holdout_stats_of(self._good)
        self.validations += 1
        self.holdout_loss = (reference, new)
        collapsed = False
        if self.config.min_spread_ratio > 0:  # the start's spread on this bank (already known while it is validated)
            start = self._start
            start_spread = reference_spread if self._validated is start else self.holdout_stats_of(start)[1]
            self.holdout_spread = (start_spread, spread)
            collapsed = spread < self.config.min_spread_ratio * start_spread
        if not collapsed and new <= reference * (1.0 + self.config.holdout_tolerance):
            self._validated = self._good
            with self._lock:
                self._weights = self._validated
            return True
        self._good = self._validated
        self._rollback()
        self.validation_rollbacks += 1
        return False

    def step(self, window: list) -> StepResult | None:
        """One verified-or-rolled-back training step on `window` (also callable without the thread); None when
        the window was skipped (its frames barely change: `min_image_change`)."""
        if len(window) != 3:
            raise ValueError(f"a fine-tuning window has 3 frames (previous, target, next), got {len(window)}")
        if self.config.min_image_change > 0 and self.image_change(window) < self.config.min_image_change:
            self.skipped_static += 1
            return None
        t0 = time.perf_counter()
        self._optimizer.zero_grad(set_to_none=True)
        loss = self.loss(window)
        value = float(loss.detach())
        self.last_loss = value
        cfg = self.config
        diverged = not math.isfinite(value) or (
            self.steps >= cfg.warmup_steps and self.mean_loss is not None
            and value > cfg.divergence_ratio * self.mean_loss
        )
        if diverged:
            self._rollback()
            return StepResult(value, False, time.perf_counter() - t0)
        self._good = _state(self.models)  # the weights that gave this finite, sane loss
        loss.backward()
        self._optimizer.step()
        self.steps += 1
        self.mean_loss = value if self.mean_loss is None else 0.9 * self.mean_loss + 0.1 * value
        if cfg.holdout_every:  # only validated weights reach inference
            if self.steps % cfg.validate_every == 0 and self.holdout:
                self._good = _state(self.models)
                self.validate()
            return StepResult(value, True, time.perf_counter() - t0)
        self._since_swap += 1
        if self._since_swap >= cfg.swap_every:
            self._since_swap = 0
            with self._lock:
                self._weights = self._good
        return StepResult(value, True, time.perf_counter() - t0)

    def _rollback(self) -> None:
        for name in TRAINED:
            getattr(self.models, name).load_state_dict(self._good[name])
        self._optimizer = self._new_optimizer()
        self.rollbacks += 1

    def take_weights(self) -> dict | None:
        """Verified weights not yet handed to inference ({'depth': state_dict, 'pose': ...}), or None."""
        with self._lock:
            weights, self._weights = self._weights, None
        return weights

    def save(self, path: str | Path | None = None) -> Path:
        """Write the verified weights (with the untouched ObjectNet) as a loadable checkpoint, atomically."""
        path = Path(path or self.config.checkpoint_path)
        snapshot = copy.deepcopy(self.models)
        weights = self._validated if self.config.holdout_every else self._good
        for name in TRAINED:
            getattr(snapshot, name).load_state_dict(weights[name])
        save_checkpoint(path, snapshot, extra={"online_finetune": {"steps": self.steps, "rollbacks": self.rollbacks,
                                                                   "loss": self.mean_loss or math.nan}})
        self.checkpoints += 1
        return path

    def status(self) -> dict[str, Any]:
        return {"steps": self.steps, "rollbacks": self.rollbacks, "loss": self.last_loss,
                "mean_loss": self.mean_loss, "checkpoints": self.checkpoints, "error": self.last_error,
                "validations": self.validations, "validation_rollbacks": self.validation_rollbacks,
                "holdout_loss": self.holdout_loss, "holdout_spread": self.holdout_spread,
                "skipped_static": self.skipped_static}

    # ------------------------------------------------------------------------------------------ thread

    def offer(self, window: list) -> None:
        """Hand the newest window over (never blocks; an unconsumed older offer is replaced)."""
        if len(window) < 3:
            return
        self._offers += 1
        every = self.config.holdout_every
        with self._lock:
            if every and self._offers % every == 0:  # held back: validation only, never trained on
                self.holdout = (self.holdout + [list(window)[-3:]])[-self.config.holdout_windows:]
                return
            self._offer = list(window)[-3:]
            self._wake.notify()

    def start(self) -> None:
        """Fine-tune in a background thread with `threads` intra-op threads of its own. One, by default: on the
        2-core EPYC an hour's soak with fine-tuning on the inference's two threads stalled 37 frames for 1-4 s
        (two intra-op teams on two cores); on one thread it gave more frames, more steps and fewer stalls,
        though not none (docs/node.md "Real image sizes")."""
        own, ready = torch.get_num_threads(), threading.Event()

        def run() -> None:
            if self.config.threads > 0:
                set_own_threads(self.config.threads)
            if self.config.nice:
                self.nice_error = lower_own_priority(self.config.nice)
            ready.set()
            self._run()

        self._thread = threading.Thread(target=run, name="online-finetune", daemon=True)
        self._thread.start()
        ready.wait()
        torch.set_num_threads(own)  # a new thread's count follows the last set_num_threads: put this one back

    def stop(self, timeout: float = 30.0) -> None:
        self._stop.set()
        with self._lock:
            self._wake.notify()
        if self._thread is not None:
            self._thread.join(timeout)

    def _run(self) -> None:
        last = 0.0
        while not self._stop.is_set():
            with self._lock:
                while self._offer is None and not self._stop.is_set():
                    self._wake.wait(0.5)
                window, self._offer = self._offer, None
            if window is None:
                break
            wait = self.config.min_interval_s - (time.monotonic() - last)
            if wait > 0 and self._stop.wait(wait):
                break
            last = time.monotonic()
            try:
                self.step(window)
                due = time.monotonic() - self._last_checkpoint >= self.config.checkpoint_every_s
                if self.config.checkpoint_path and due:
                    self.save()
                    self._last_checkpoint = time.monotonic()
            except Exception as exc:  # noqa: BLE001 - a failed step must not end fine-tuning or the node
                self.last_error = f"{type(exc).__name__}: {exc}"
