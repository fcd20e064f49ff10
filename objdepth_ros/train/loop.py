"""The step loop shared by depth training and ObjectNet pretraining: sampling, logging, checkpoints, resume.

A subclass builds `dataset`, `models`, `optimizer` and implements `train_step(batch) -> logs`; this class
runs `total_steps` steps from `self.step` (exactly resumable, see `train.run`), logs every `log_every`
steps to TensorBoard and metrics.jsonl, writes sample images, validates, checkpoints last.pt/best.pt,
and turns Ctrl-C into a saved checkpoint and exit status 130. Under torchrun only rank 0 writes.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from ..model.networks import Models, build_models
from ..model.precision import resolve_precision
from . import distributed as dist_utils
from .config import TrainConfig
from .run import RunFolder, StopFlag, load_weights, rng_state, set_rng_state
from .windows import StepSampler

INTERRUPTED = 130

# The networks each command starts from their initialisation (ImageNet or random), not from a checkpoint,
# and the torchvision ImageNet file each needs.
FRESH_NETWORKS = {"train": ("depth", "pose"), "train-objects": ("objects",)}
NETWORK_NAMES = {"depth": "DepthNet", "pose": "PoseNet", "objects": "ObjectNet"}
# What starting from scratch costs (/work/shared/reference: Monodepth2's README, monocular 640x192, KITTI
# Eigen split): abs rel 0.115 from ImageNet, 0.132 without it (trained 30 epochs instead of 20).
SCRATCH_COST = {
    "depth": "Monodepth2 reports abs rel 0.132 on KITTI from scratch against 0.115 from ImageNet (+0.017)",
    "objects": "M3D-RPN starts DenseNet121 from ImageNet; its cost from scratch is not reported (the CPU "
               "recipe's ObjectNet trains from scratch, docs/models.md)",
}


class TrainingLoop(ABC):
    """Base of `Trainer` and `ObjectPretrainer` (see the module docstring)."""

    name = "train"
    models: Models
    optimizer: torch.optim.Optimizer
    dataset: Dataset
    val: Dataset | None = None
    collate: Callable[[list], dict]

    def __init__(self, config: TrainConfig, out: str | Path, resume: bool, device: str, show_progress: bool):
        """What both loops share: process group and device, run folder, seeds, threads, the model config and
        the run section's intervals. `self.cfg` is `config` (a subclass may replace it)."""
        run = config.run
        self.dist = dist_utils.setup(device)
        self.device = self.dist.device
        self.run_dir = RunFolder(out, write=self.dist.is_main)
        self.resume, self.show_progress, self.seed = resume, show_progress, run.seed
        self.step = 0
        self.best = math.inf
        self._interval_losses: list[float] = []
        self._last_visuals: dict | None = None
        torch.manual_seed(run.seed)
        np.random.seed(run.seed % 2**32)
        if run.threads > 0:
            torch.set_num_threads(run.threads)
        self.cfg = config
        self.model_cfg = config.model_config()
        self.log_every, self.image_every, self.num_workers = run.log_every, run.image_every, run.num_workers
        self.checkpoint_every, self.val_every = run.checkpoint_every, run.val_every
        self.check_imagenet_given()

    # -- to implement -----------------------------------------------------------------------------------

    total_steps: int
    batch_size: int
    log_every = 10
    image_every = 500
    checkpoint_every = 500
    val_every = 500
    num_workers = 0

    @abstractmethod
    def train_step(self, batch: dict) -> dict[str, float]:
        """One optimisation step; returns its scalars (at least `loss/total`)."""

    @abstractmethod
    def validate(self) -> dict[str, float]:
        """Validation scalars; `val/loss/total` decides best.pt."""

    def config_dict(self) -> dict[str, Any]:
        """The configuration written to RUN_DIR/config.yaml (with the model config before object scaling)."""
        return self.cfg.resolved_dict()

    @abstractmethod
    def before_step(self) -> None:
        """Hook at the start of every step (stage changes)."""

    def sample_image(self) -> np.ndarray | None:
        return None

    def state_extra(self) -> dict[str, Any]:
        return {}

    @abstractmethod
    def restore_extra(self, state: dict[str, Any]) -> None:
        """Called before the optimizer state is loaded (e.g. to rebuild stage-dependent param groups)."""

    # -- shared -----------------------------------------------------------------------------------------

    def warn(self, message: str) -> None:
        """A line on the console (above the progress bar) from the main process."""
        if self.dist.is_main:
            tqdm.write(f"objdepth {self.name}: {message}")

    def fresh_networks(self) -> tuple[str, ...]:
        """The networks this run starts from their initialisation rather than from a checkpoint (none when
        resuming): the ones ImageNet weights are for."""
        return () if self.resume else FRESH_NETWORKS.get(self.name, ())

    def _imagenet_file(self, net: str) -> str:
        """The torchvision architecture whose ImageNet state dict initialises `net`'s encoder."""
        if net == "objects":
            return "densenet121"
        return getattr(self.model_cfg, net).encoder

    @staticmethod
    def _cost(net: str) -> str:
        """What starting `net`'s encoder from scratch costs, as reported."""
        return SCRATCH_COST["objects" if net == "objects" else "depth"]

    def _require_imagenet(self, missing: tuple[str, ...]) -> None:
        """Refuse (one line) to start `missing` networks from scratch when `model.require_imagenet` is set."""
        if not missing or not self.model_cfg.require_imagenet:
            return
        files = sorted({self._imagenet_file(n) for n in missing})
        nets = " and ".join(NETWORK_NAMES[n] for n in missing)
        raise ValueError(
            f"this config starts {nets} from ImageNet, as the paper (model.require_imagenet): give "
            f"--imagenet-weights with the torchvision-format {' and '.join(files)} state dict"
            f"{'s' if len(files) > 1 else ''} (e.g. torchvision's {files[0]}-*.pth); {self._cost(missing[0])}; "
            "--from-scratch trains without them"
        )

    def check_imagenet_given(self) -> None:
        """Before any data is read: refuse a run that requires ImageNet weights and names no file."""
        if not self.model_cfg.imagenet_weights:
            self._require_imagenet(self.fresh_networks())

    def load_imagenet(self, models: Models, paths: tuple[str, ...]) -> None:
        """Initialise the encoders of the fresh networks from torchvision ImageNet files
        (`model.imagenet_weights`); refuses when `model.require_imagenet` and a fresh network got none; logs,
        for every fresh network, whether its encoder starts from ImageNet or from scratch."""
        fresh = self.fresh_networks()
        reports = models.load_imagenet_files(paths) if paths and fresh else {}
        self._require_imagenet(tuple(n for n in fresh if n not in reports))
        for net in fresh:
            if net in reports:
                summary = reports[net].summary().replace("\n", "; ")
                self.warn(f"{NETWORK_NAMES[net]} encoder ({self._imagenet_file(net)}) starts from ImageNet: {summary}")
            else:
                why = f"no {self._imagenet_file(net)} file in --imagenet-weights" if paths else "no --imagenet-weights"
                self.warn(f"{NETWORK_NAMES[net]} encoder starts from scratch ({why}; {self._cost(net)})")

    def build_networks(self) -> Models:
        """The three networks of `model_cfg`, ImageNet-initialised where configured (new runs), on the device."""
        models = build_models(self.model_cfg)
        self.load_imagenet(models, self.model_cfg.imagenet_weights)
        return models.to(self.device)

    def choose_precision(self, configured: str) -> str:
        """fp32 or bf16 for the network forwards; `auto` is resolved here and the choice is logged."""
        choice = resolve_precision(configured, self.device)
        self.warn(f"precision {choice.precision} ({choice.reason})")
        return choice.precision

    def to_device(self, batch: dict) -> dict:
        return {k: v.to(self.device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}

    def state(self) -> dict[str, Any]:
        return {
            "kind": self.name,
            "step": self.step,
            "optimizer": self.optimizer.state_dict(),
            "rng": rng_state(),
            "best": self.best,
            "total_steps": self.total_steps,
            "world": self.dist.world,
            **self.state_extra(),
        }

    def restore(self) -> None:
        payload, state = self.run_dir.load_state()
        if state.get("kind", self.name) != self.name:
            raise ValueError(
                f"{self.run_dir.last} is an 'objdepth {state.get('kind')}' run; resume it with that command"
            )
        load_weights(self.models, payload)
        self.step = int(state["step"])
        self.best = float(state["best"])
        self.restore_extra(state)
        self.optimizer.load_state_dict(state["optimizer"])
        set_rng_state(state["rng"])

    def loader(self) -> DataLoader:
        sampler = StepSampler(len(self.dataset), self.batch_size, self.total_steps, self.seed, self.step,
                              self.dist.rank, self.dist.world)
        g = torch.Generator()
        g.manual_seed(self.seed)  # the loader never draws from the global RNG (exact resumption)
        return DataLoader(self.dataset, batch_sampler=sampler, collate_fn=self.collate, num_workers=self.num_workers,
                          generator=g)

    def checkpoint(self) -> None:
        """last.pt; best.pt too when, without validation bags, this interval's mean loss is the lowest yet."""
        best = False
        if self.val is None and self._interval_losses:
            score = float(np.mean(self._interval_losses))
            self._interval_losses = []
            if score < self.best:
                self.best, best = score, True
        self.run_dir.save(self.models, self.state(), best=best)

    def validate_and_keep_best(self) -> None:
        if not self.dist.is_main:
            return
        logs = self.validate()
        self.run_dir.log(self.step, logs)
        score = logs.get("val/loss/total", math.inf)
        if score < self.best:
            self.best = score
            self.run_dir.save(self.models, self.state(), best=True)

    def run(self) -> int:
        """Train to `total_steps` (or Ctrl-C); returns the exit status (0, or 130 when interrupted)."""
        self.run_dir.prepare(self.config_dict(), self.resume)
        if self.resume:
            self.restore()
            self.run_dir.truncate_metrics(self.step + 1)
        status = 0
        bar = tqdm(total=self.total_steps, initial=self.step, desc=self.name, unit="step", dynamic_ncols=True,
                   disable=not (self.show_progress and self.dist.is_main))
        t0, seen = time.perf_counter(), 0
        try:
            with StopFlag() as stop:
                for batch in self.loader():
                    self.before_step()
                    logs = self.train_step(self.to_device(batch))
                    self.step += 1
                    seen += self.batch_size
                    logs = dist_utils.mean_across(logs, self.dist)
                    self._interval_losses.append(logs["loss/total"])
                    bar.update(1)
                    bar.set_postfix(loss=f"{logs['loss/total']:.4f}")
                    if self.step % self.log_every == 0 or self.step == 1:
                        logs["time/samples_per_s"] = seen / max(1e-9, time.perf_counter() - t0)
                        self.run_dir.log(self.step, logs)
                    if self.step % self.image_every == 0 and self.dist.is_main:
                        img = self.sample_image()
                        if img is not None:
                            self.run_dir.image(self.step, "sample", img)
                    if self.val is not None and self.step % self.val_every == 0:
                        self.validate_and_keep_best()
                    done = self.step >= self.total_steps
                    if self.step % self.checkpoint_every == 0 or done:
                        self.checkpoint()
                    if dist_utils.any_across(stop.requested, self.dist):
                        if not done:
                            self.checkpoint()
                            tqdm.write(f"interrupted at step {self.step}: saved {self.run_dir.last}; "
                                       "continue with --resume")
                            status = INTERRUPTED
                        break
        finally:
            bar.close()
            self.run_dir.close()
            dist_utils.barrier(self.dist)
        return status
