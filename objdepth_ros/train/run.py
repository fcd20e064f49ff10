"""The run folder shared by `objdepth train` and `objdepth train-objects`, and exact resumption.

    RUN_DIR/config.yaml            the training config used (model config inlined), written at start
    RUN_DIR/checkpoints/last.pt    model/checkpoint.py format; what `objdepth infer` and the node load
    RUN_DIR/checkpoints/best.pt    the same, at the best validation (or training-interval) loss so far
    RUN_DIR/metrics.jsonl          one JSON line per logged step (the TensorBoard scalars, for scripts)
    RUN_DIR/tb/                    TensorBoard event files
    RUN_DIR/samples/               sample images (PNG)

Checkpoints carry the trainer state in `extra["train"]`: step, optimizer and scheduler state dicts, the
RNG states of torch, NumPy and Python, and the best score. Sampling and augmentation are functions of
(seed, step) (see train.windows.StepSampler), so a resumed run continues with exactly the batches, random
draws and therefore the losses the uninterrupted run would have had.

Ctrl-C (SIGINT) or SIGTERM sets a flag; the loop finishes the current step, saves last.pt and exits
with status 130. A second Ctrl-C aborts at once.
"""

from __future__ import annotations

import contextlib
import json
import random
import signal
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from ..atomic import write_bytes, write_text
from ..model.checkpoint import CheckpointError, read_checkpoint, save_checkpoint
from ..model.networks import Models


def rng_state() -> dict[str, Any]:
    """Every RNG a training step draws from (NumPy/Python states as tensors/lists, checkpoint-safe)."""
    np_state = np.random.get_state()
    py = random.getstate()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {"key": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2]),
                  "has_gauss": int(np_state[3]), "gauss": float(np_state[4])},
        "python": {"version": py[0], "state": list(py[1]), "gauss": py[2]},
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


class StopFlag:
    """SIGINT/SIGTERM -> `requested` (finish the step, save, exit); a second SIGINT raises at once."""

    def __init__(self) -> None:
        self.requested = False
        self._old: dict[int, Any] = {}

    def _handle(self, signum, frame) -> None:
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> StopFlag:
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(ValueError):  # not the main thread: no signal handling
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


class RunFolder:
    """Paths, config, metrics and checkpoints of one run (written by rank 0 only)."""

    def __init__(self, root: str | Path, write: bool = True):
        self.root = Path(root)
        self.write = write
        self.checkpoints = self.root / "checkpoints"
        self.last = self.checkpoints / "last.pt"
        self.best = self.checkpoints / "best.pt"
        self.config_path = self.root / "config.yaml"
        self.metrics_path = self.root / "metrics.jsonl"
        self.samples = self.root / "samples"
        self._tb = None

    def prepare(self, config: dict[str, Any], resume: bool) -> None:
        """Create the folder; refuse to overwrite a previous run unless resuming."""
        if resume:
            if not self.last.is_file():
                raise CheckpointError(
                    f"--resume: {self.last} does not exist; start a new run without --resume, or give the RUN_DIR "
                    "of an earlier run"
                )
        elif self.last.exists():
            raise FileExistsError(
                f"{self.root} already holds a run ({self.last}); pass --resume to continue it or choose a new --out"
            )
        if self.write:
            self.checkpoints.mkdir(parents=True, exist_ok=True)
            write_text(self.config_path, yaml.safe_dump(config, sort_keys=False))

    def saved_config(self) -> dict[str, Any]:
        if not self.config_path.is_file():
            raise FileNotFoundError(f"{self.config_path} is missing; the run folder is incomplete")
        return yaml.safe_load(self.config_path.read_text())

    # -- metrics ----------------------------------------------------------------------------------------

    @property
    def tensorboard(self):
        if self._tb is None and self.write:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.root / "tb"))
        return self._tb

    def log(self, step: int, scalars: dict[str, float]) -> None:
        if not self.write:
            return
        tb = self.tensorboard
        for k, v in scalars.items():
            tb.add_scalar(k, v, step)
        with open(self.metrics_path, "a") as fh:
            fh.write(json.dumps({"step": step, **{k: float(v) for k, v in scalars.items()}}) + "\n")

    def truncate_metrics(self, start_step: int) -> None:
        """On resume, drop metric lines the interrupted run logged after its checkpoint."""
        if not self.write or not self.metrics_path.is_file():
            return
        lines = [ln for ln in self.metrics_path.read_text().splitlines() if ln.strip()]
        kept = [ln for ln in lines if json.loads(ln)["step"] < start_step]
        write_text(self.metrics_path, "".join(ln + "\n" for ln in kept))

    def read_metrics(self) -> list[dict[str, float]]:
        if not self.metrics_path.is_file():
            return []
        return [json.loads(ln) for ln in self.metrics_path.read_text().splitlines() if ln.strip()]

    def image(self, step: int, name: str, rgb: np.ndarray) -> None:
        """Sample image (H, W, 3) uint8 to TensorBoard and samples/<name>_<step>.png."""
        if not self.write:
            return
        import cv2

        self.tensorboard.add_image(name, rgb, step, dataformats="HWC")
        self.samples.mkdir(parents=True, exist_ok=True)
        path = self.samples / f"{name}_{step:07d}.png"
        ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        if ok:
            write_bytes(path, buf.tobytes())

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()
            self._tb = None

    # -- checkpoints ------------------------------------------------------------------------------------

    def save(self, models: Models, state: dict[str, Any], best: bool = False) -> None:
        if not self.write:
            return
        save_checkpoint(self.last, models, extra={"train": state})
        if best:
            save_checkpoint(self.best, models, extra={"train": state})

    def load_state(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """(payload, train state) of last.pt; CheckpointError when missing, corrupt or not a training run."""
        payload = read_checkpoint(self.last)
        state = payload.get("extra", {}).get("train")
        if not isinstance(state, dict) or "step" not in state:
            raise CheckpointError(f"{self.last} holds no trainer state; it was not written by objdepth train")
        return payload, state


NETWORKS = ("depth", "pose", "objects")


def load_weights(models: Models, payload: dict[str, Any], names: tuple[str, ...] = NETWORKS) -> None:
    """Copy the named networks' weights from a checkpoint payload (same architecture required)."""
    for name in names:
        load_network(getattr(models, name), payload, name)


def load_network(net: torch.nn.Module, payload: dict[str, Any], name: str) -> None:
    """Copy network `name`'s weights from a checkpoint payload into `net` (same architecture required)."""
    try:
        net.load_state_dict(payload["state_dict"][name], strict=True)
    except (KeyError, RuntimeError) as exc:
        raise CheckpointError(f"checkpoint weights for '{name}' do not fit this model config: {exc}") from exc
