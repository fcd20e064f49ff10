"""`objdepth demo`: the whole system on the embedded synthetic world, from nothing to a report.

Steps, each an `objdepth` command line run in-process (so the report's commands are exactly what ran):
synthetic train and held-out test drives (different seeds) -> ObjectNet pretraining -> depth + pose
training: the Monodepth2 `baseline`, then mode `full` (the baseline fine-tuned with object-aware warping, scale
loss, joint fine-tuning) -> offline inference on the test drives -> depth / odometry /
object evaluation -> a live replay of one test drive through the ROS 2 node with recording on -> viz
panels -> OUT/report/report.md and report.html (tables, scale curve, figures, commands, timings).
With `reuse`, finished steps of an earlier run in the same folder are kept (and interrupted training
resumes); anything downstream of a step that ran again runs again.

On the CPU, ObjectNet pretraining and the baseline need nothing of each other, so they run side by side (two
lanes): ObjectNet in a child process on half the threads, the baseline in-process on the other half; the full
model then trains on all of them. On 2 cores a second intra-op thread makes a training step only 1.2-1.5x
faster, while two one-thread trainings side by side each keep their one-thread speed (docs/demo.md, "Two lanes").
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from ..atomic import write_text
from ..resources import config_file
from ..runtime.backends import resident_mb
from .replay import compare_recordings, replay_through_node
from .report import write_report

TRAIN_CONFIG = "train_synth_cpu.yaml"  # in the installed share/objdepth_ros/config (resources.config_file)
NODE_PARAMS = "objdepth_node.yaml"
MODELS = ("baseline", "full")
Runner = Callable[[list[str]], int]
INTERRUPTED = 130  # exit status of a training run stopped by Ctrl-C (train.loop.INTERRUPTED)


class DemoError(RuntimeError):
    """A demo step failed; the message names the step and its command."""


@dataclass(frozen=True)
class DemoSettings:
    """Sizes and lengths of one demo run (the full default, or the test suite's `quick` mode)."""

    size: tuple[int, int] = (640, 192)  # rendered drives = ObjectNet's input (depth networks: 192x64)
    train_seeds: tuple[int, ...] = (11, 12, 13, 14)
    test_seeds: tuple[int, ...] = (101, 102)  # held out: never seen in training
    train_frames: int = 100  # per training drive; 200: a better ObjectNet, worse depth (docs/demo.md)
    # drives ObjectNet alone pretrains on, besides the training drives: at its 400 steps a detector that saw
    # three times the cars localises them better in 3D, while the depth is better on fewer drives (docs/demo.md)
    object_seeds: tuple[int, ...] = (15, 16, 17, 18, 19, 20, 21, 22)
    test_frames: int = 50
    objects_steps: int = 650  # ObjectNet pretraining at 640x192, one thread beside the baseline (docs/demo.md)
    # > 0: on random crops this wide (`train-objects --crop-width`). 1200 steps on 320-px crops take the lane's
    # time of 650 on whole frames; they placed 1-2 points more cuboids right on the validation drives, and the
    # demo with them found fewer test cars (docs/demo.md "Small far cars and half-width crops"), so 0
    objects_crop_width: int = 0
    # its learning rate at that short schedule: twice the recipe's pretrain.lr (0.003, set for 5000 steps) found
    # more cars on 8 validation drives, 51.6 % / 43.4 % against 47.6 % / 41.0 % (two seeds each; docs/demo.md)
    objects_lr: float = 0.006
    depth_steps: int = 1300  # the baseline (Monodepth2), from scratch
    finetune_steps: int = 600  # full: the baseline's DepthNet and PoseNet fine-tuned with objects (docs/demo.md)
    viz_every: int = 5
    replay_rate: float = 1.0  # bag playback speed into the node (1 = the camera's 10 Hz)
    device: str = "cpu"  # training, inference and the node: cpu | cuda | auto
    # ObjectNet pretraining beside the baseline, each on half the threads (CPU only; docs/demo.md "Two lanes")
    lanes: bool = True
    threads: int = 0  # intra-op threads of the whole demo; 0 = torch's default (the physical cores)
    # the shipped config/train_synth_cpu.yaml; "" (quick mode): a tiny-model config written into the run
    train_config: str = field(default_factory=lambda: str(config_file(TRAIN_CONFIG)))
    # scene config of the training and ObjectNet drives; "" = the default world. The shipped
    # config/synth_sim2real.yaml (vans, trucks, denser traffic) bought 0.026 median-scaled abs rel on real
    # KITTI frames and no more (docs/real-frames.md), so it is not the default; test drives never take it
    world_config: str = ""

    def __post_init__(self) -> None:
        seen = set(self.test_seeds) & (set(self.train_seeds) | set(self.object_seeds))
        if seen:
            raise ValueError(f"test seeds {sorted(seen)} are also training seeds: the test drives must be held out")


QUICK = DemoSettings(size=(128, 64), train_seeds=(1,), object_seeds=(4,), test_seeds=(2, 3), train_frames=6,
                     test_frames=5, objects_steps=2, objects_crop_width=64,
                     depth_steps=2, finetune_steps=2, viz_every=2, replay_rate=4.0,
                     train_config="", threads=2)  # two lanes on any machine, so that the suite runs them

# quick mode: a model small enough for a training step in a fraction of a second at 128x64
QUICK_MODEL = {
    "input_size": [128, 64],
    "depth": {"width": 0.25, "decoder_channels": [4, 8, 16, 32, 64]},
    "pose": {"width": 0.25, "decoder_channels": 32},
    "objects": {"growth_rate": 8, "block_config": [2, 2, 2, 2], "num_init_features": 16, "head_channels": 32,
                "classes": ["Car"], "score_thresh": 0.0, "max_dets": 16, "pre_nms": 64},
}


@dataclass
class Step:
    """One demo step: its command line(s), what it writes, and how it went."""

    name: str
    argv: list[str]  # the objdepth command ([] for the replay, whose commands are in `shown`)
    outputs: list[Path]
    inputs: list[Path] = field(default_factory=list)  # outputs of earlier steps it reads
    shown: list[str] = field(default_factory=list)  # command lines for the report (default: argv)
    always: bool = False  # cheap steps (evaluation, replay, viz) run on every call, --reuse or not
    background: bool = False  # runs in the ObjectNet lane, beside the demo's own steps (see `Lane`)
    status: str = "pending"  # ran | reused
    seconds: float = 0.0
    rss_mb: float | None = None  # the demo process's resident memory after the step (Linux)
    note: str = ""

    def commands(self) -> list[str]:
        return self.shown or ["objdepth " + shlex.join(self.argv)]


# ------------------------------------------------------------------------------------------- planning


class Layout:
    """Where everything goes under OUT."""

    def __init__(self, out: Path, s: DemoSettings):
        self.out = out
        self.data = out / "data"
        w, h = s.size
        world = f"_{Path(s.world_config).stem}" if s.world_config else ""  # --reuse never mixes two worlds
        self.train = [self.data / f"train_s{seed}_{w}x{h}_f{s.train_frames}{world}" for seed in s.train_seeds]
        self.objects_only = [self.data / f"objects_s{seed}_{w}x{h}_f{s.train_frames}{world}"
                             for seed in s.object_seeds]
        self.test = [self.data / f"test_s{seed}_{w}x{h}_f{s.test_frames}" for seed in s.test_seeds]
        self.objnet = out / "objnet"
        self.report = out / "report"
        self.replay = out / "replay" / f"full_{self.test[0].name}"

    def run(self, model: str) -> Path:
        return self.out / model

    def checkpoint(self, run: Path) -> Path:
        return run / "checkpoints" / "last.pt"

    def pred(self, model: str, test: Path) -> Path:
        return self.out / "pred" / model / test.name

    def eval_json(self, model: str, what: str) -> Path:
        return self.report / "eval" / model / f"{what}.json"


def quick_config(path: Path) -> Path:
    """The quick mode's training config: config/train_synth_cpu.yaml with the tiny model and batch 2."""
    cfg = yaml.safe_load(config_file(TRAIN_CONFIG).read_text())
    cfg["model"] = QUICK_MODEL
    cfg["optim"]["batch_size"] = 2
    cfg["pretrain"]["batch_size"] = 2
    cfg["run"].update({"log_every": 1, "image_every": 1000, "checkpoint_every": 1000, "val_every": 1000})
    cfg["objects"]["min_mask_fraction"] = 0.01  # an ObjectNet trained 2 steps still owns some pixels
    return write_text(path, "# written by objdepth demo --quick: config/train_synth_cpu.yaml with a tiny model\n"
                      + yaml.safe_dump(cfg, sort_keys=False))


def test_drive_config(path: Path, index: int) -> Path:
    """Scene config of held-out drive `index`: its own start time, 1000 s after the previous drive's.

    The test drives are evaluated together and predictions pair with ground truth by stamp, so no two
    drives may share stamps (every synthetic drive otherwise starts at the same default epoch).
    """
    from ..synth.config import SynthConfig

    stamp = SynthConfig().start_stamp_ns + (index + 1) * 1000 * 10**9
    return write_text(path, f"# written by objdepth demo: held-out drive {index} starts at its own time\n"
                            f"start_stamp_ns: {stamp}\n")


def lane_threads(s: DemoSettings) -> tuple[int, int, int] | None:
    """Intra-op threads of (ObjectNet pretraining, the baseline, the full model) when the two first run side by
    side, or None when they run one after the other (lanes off, a GPU, or a single thread)."""
    total = s.threads or _default_threads()
    if not s.lanes or s.device != "cpu" or total < 2:
        return None
    return total // 2, total - total // 2, total


def _default_threads() -> int:
    import torch

    return torch.get_num_threads()


def plan(lay: Layout, s: DemoSettings, domain_id: int) -> list[Step]:
    """The demo's steps in order."""
    w, h = s.size
    lanes = lane_threads(s)
    steps: list[Step] = []

    def drives(kind: str, bags: list[Path], seeds: tuple[int, ...], frames: int, lane: bool = False) -> list[Step]:
        out = []
        for k, (bag, seed) in enumerate(zip(bags, seeds)):
            argv = ["synth", "--out", str(bag), "--frames", str(frames), "--seed", str(seed), "--size", f"{w}x{h}"]
            if kind == "test":
                argv += ["--config", str(test_drive_config(lay.out / "config" / f"synth_{bag.name}.yaml", k))]
            elif s.world_config:
                argv += ["--config", s.world_config]
            if lanes and kind != "train":  # rendered while the other lane works: one process each
                argv += ["--workers", str(lanes[0] if lane else lanes[1])]
            out.append(Step(f"synthetic {kind} drive, seed {seed}", argv, [bag], background=lane))
        return out

    steps += drives("train", lay.train, s.train_seeds, s.train_frames)
    # the ObjectNet lane renders its own drives, while the demo renders the test drives and trains the baseline
    steps += drives("ObjectNet-only", lay.objects_only, s.object_seeds, s.train_frames, lane=lanes is not None)
    cfg = s.train_config
    node_params = config_file(NODE_PARAMS)

    def common(bags: list[Path]) -> list[str]:
        return ["--config", cfg, "--data", *map(str, bags), "--device", s.device]

    def threads(k: int) -> list[str]:
        if lanes:
            return ["--threads", str(lanes[k])]
        return ["--threads", str(s.threads)] if s.threads else []

    object_bags = [*lay.train, *lay.objects_only]
    beside = ", beside the baseline" if lanes else ""
    steps.append(Step(f"ObjectNet pretraining (supervised, ground-truth boxes){beside}",
                      ["train-objects", *common(object_bags), "--out", str(lay.objnet),
                       "--steps", str(s.objects_steps), "--lr", f"{s.objects_lr:g}",
                       *(["--crop-width", str(s.objects_crop_width)] if s.objects_crop_width else []), *threads(0)],
                      [lay.checkpoint(lay.objnet)], object_bags, background=lanes is not None))
    steps += drives("test", lay.test, s.test_seeds, s.test_frames)
    objnet = lay.checkpoint(lay.objnet)
    baseline = lay.checkpoint(lay.run("baseline"))
    for model in MODELS:  # the baseline first: full starts from it
        steps_n = s.depth_steps if model == "baseline" else s.finetune_steps
        argv = ["train", *common(lay.train), "--out", str(lay.run(model)), "--steps", str(steps_n), "--mode", model,
                *threads(1 if model == "baseline" else 2)]
        inputs = list(lay.train)
        name = f"depth + pose training, mode {model}"
        if model != "baseline":
            argv += ["--objects-checkpoint", str(objnet), "--init", str(baseline)]
            inputs += [objnet, baseline]
            name = f"mode {model}: the baseline fine-tuned with objects"
        steps.append(Step(name, argv, [lay.checkpoint(lay.run(model))], inputs))
    for model in MODELS:
        for test in lay.test:
            out = lay.pred(model, test)
            argv = ["infer", "--checkpoint", str(lay.checkpoint(lay.run(model))), "--bag", str(test), "--out", str(out),
                    "--params", str(node_params), "--device", s.device]
            if model == "baseline":
                argv.append("--no-objects")  # Monodepth2 has no objects (and so no scale correction)
            steps.append(Step(f"inference, {model}, {test.name}", argv, [out], [lay.checkpoint(lay.run(model)), test]))
    for model in MODELS:
        preds = [str(lay.pred(model, t)) for t in lay.test]
        for what in ("depth", "odom") + (("objects",) if model != "baseline" else ()):
            json_path = lay.eval_json(model, what)
            argv = ["eval", what, "--pred", *preds, "--gt", *map(str, lay.test), "--json", str(json_path),
                    "--plots", str(json_path.parent / "plots")]
            if what == "objects":
                argv += ["--classes", "Car"]  # the synthetic world has cars only
            steps.append(Step(f"evaluation, {what}, {model}", argv, [json_path],
                              [lay.pred(model, t) for t in lay.test], always=True))
    ckpt = lay.checkpoint(lay.run("full"))
    shown = [f"ROS_DOMAIN_ID={domain_id} objdepth_node --ros-args --params-file {node_params} "
             f"-p checkpoint:={ckpt} -p record.path:={lay.replay} -p queue_size:={s.test_frames + 10} "
             f"-p input_reliability:=reliable -p device:={s.device} "
             "-r image:=/camera/image_raw -r camera_info:=/camera/camera_info &",
             f"ROS_DOMAIN_ID={domain_id} objdepth play {lay.test[0]} --rate {s.replay_rate:g} "
             "--topics /camera/image_raw /camera/camera_info --wait-for /camera/image_raw /camera/camera_info",
             "kill -INT %1  # the node finalises its recording on shutdown"]
    steps.append(Step(f"live replay of {lay.test[0].name} through the ROS 2 node, recording on", [], [lay.replay],
                      [ckpt, lay.test[0]], shown=shown, always=True))
    viz = lay.report / "viz" / "full"
    steps.append(Step("visualization of the full model on a test drive",
                      ["viz", str(lay.pred("full", lay.test[0])), "--gt", str(lay.test[0]), "--out", str(viz),
                       "--every", str(s.viz_every), "--video", "--sheet", "8", "--overwrite"],
                      [viz / "contact_sheet.png"], [lay.pred("full", lay.test[0])], always=True))
    return steps


# ------------------------------------------------------------------------------------------ execution


def _checkpoint_step(path: Path) -> tuple[int, int] | None:
    """(step, total_steps) of a training checkpoint, or None when it cannot be read."""
    from ..model.checkpoint import CheckpointError, read_checkpoint

    try:
        state = read_checkpoint(path).get("extra", {}).get("train", {})
    except CheckpointError:
        return None
    if "step" not in state:
        return None
    return int(state["step"]), int(state.get("total_steps", state["step"]))


def _prepare(step: Step, reuse: bool, fresh: set[Path]) -> bool:
    """Decide whether `step` runs; adapts its command for outputs left by an earlier run. True = run it."""
    stale = any(p in fresh for p in step.inputs)
    if step.always:
        return True
    exists = all(p.exists() for p in step.outputs)
    if step.argv and step.argv[0] in ("train", "train-objects"):
        if not step.outputs[0].exists():
            return True
        progress = _checkpoint_step(step.outputs[0])
        target = int(step.argv[step.argv.index("--steps") + 1])
        if progress is not None and progress[1] != target:
            stale = True  # a schedule of another length: its stages do not fit this one
        if reuse and not stale and progress is not None and progress[0] >= progress[1]:
            return False
        if reuse and not stale and progress is not None:
            step.argv.append("--resume")  # an interrupted earlier run continues exactly
            step.note = f"resumed at step {progress[0]}"
            return True
        run_dir = step.outputs[0].parent.parent
        shutil.rmtree(run_dir)  # only inside the demo's own folder; the inputs changed or it is unreadable
        step.note = "earlier run discarded (its inputs or length changed)"
        return True
    if reuse and exists and not stale:
        return False
    if exists:
        step.argv.append("--force" if step.argv[0] == "synth" else "--overwrite")
    return True


def _run_step(step: Step, run: Runner) -> None:
    try:
        code = run(step.argv)
    except SystemExit as exc:  # argparse rejected the arguments
        code = exc.code if isinstance(exc.code, int) else 2
    if code == INTERRUPTED:
        raise KeyboardInterrupt  # Ctrl-C inside a training step: it saved last.pt, --reuse resumes
    if code != 0:
        raise DemoError(f"step '{step.name}' failed with status {code}: {step.commands()[0]}")


class Lane:
    """Steps run one after another, each as `python -m objdepth_ros.cli ARGV` in a child process, in a thread
    beside the demo's own steps (the ObjectNet lane: its drives, then its pretraining).

    Each step's output goes to a log file of its own (two progress bars on one terminal are unreadable). The
    demo waits for a lane step before the first step that reads its outputs. After a failure the lane runs
    nothing more. On Ctrl-C the child gets SIGINT as well (the same process group): a training run saves
    last.pt, and `--reuse` resumes it as any other step.
    """

    def __init__(self) -> None:
        self._queue: queue.Queue[tuple[Step, Path] | None] = queue.Queue()
        self._done: dict[int, threading.Event] = {}
        self._codes: dict[int, int | None] = {}
        self._logs: dict[int, Path] = {}
        self._proc: subprocess.Popen | None = None
        self._stopping = False
        self._thread = threading.Thread(target=self._work, daemon=True)
        self._thread.start()

    def add(self, step: Step, log: Path) -> None:
        self._done[id(step)] = threading.Event()
        self._logs[id(step)] = log
        self._queue.put((step, log))

    def _work(self) -> None:
        failed = False
        while (item := self._queue.get()) is not None:
            step, log = item
            code = None
            if not (failed or self._stopping):
                log.parent.mkdir(parents=True, exist_ok=True)
                t0 = time.perf_counter()
                with log.open("w") as out:
                    self._proc = subprocess.Popen([sys.executable, "-m", "objdepth_ros.cli", *step.argv], stdout=out,
                                                  stderr=subprocess.STDOUT)
                    _, status, usage = os.wait4(self._proc.pid, 0)  # this child's own peak memory, not the lane's
                    code = self._proc.returncode = os.waitstatus_to_exitcode(status)
                step.seconds = time.perf_counter() - t0
                step.rss_mb = usage.ru_maxrss / 1024  # KiB on Linux
                step.note = ", ".join(filter(None, (step.note, f"own process, peak {step.rss_mb:.0f} MB")))
                failed = code != 0
            self._codes[id(step)] = code
            self._done[id(step)].set()

    def wait(self, step: Step) -> None:
        """Block until `step` has run; its failure raises DemoError with its log's last lines."""
        self._done[id(step)].wait()
        code, log = self._codes[id(step)], self._logs[id(step)]
        if code in (INTERRUPTED, -signal.SIGINT, -signal.SIGTERM):
            raise KeyboardInterrupt  # Ctrl-C reached the child too: it saved last.pt, --reuse resumes
        if code is None:
            raise DemoError(f"step '{step.name}' did not run: a step before it in its lane failed")
        if code != 0:
            tail = log.read_text(errors="replace").replace("\r", "\n").strip().splitlines()[-3:]
            raise DemoError(f"step '{step.name}' failed with status {code}: {step.commands()[0]}\n  "
                            + "\n  ".join(tail) + f"\n  (its whole log: {log})")

    def close(self) -> None:
        """Let the queued steps finish and end the thread."""
        self._queue.put(None)
        self._thread.join()

    def stop(self) -> None:
        """After the demo failed or was interrupted: run nothing more and let the running child save and exit.
        SIGTERM, not SIGINT: a training run takes either as 'save and stop', but a second SIGINT (the terminal's
        Ctrl-C reached it already) would abort the save."""
        self._stopping = True
        proc = self._proc
        if proc is not None and proc.returncode is None:  # the lane thread reaps it (os.wait4), not this one
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGTERM)
        self._queue.put(None)
        self._thread.join(timeout=120)
        if self._thread.is_alive() and proc is not None:  # the child ignored SIGTERM for two minutes
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGKILL)
            self._thread.join()


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _domain_id() -> int:
    env = os.environ.get("ROS_DOMAIN_ID", "")
    return int(env) if env.isdigit() else 100 + os.getpid() % 100  # away from the default domain 0


def run_demo(out: str | Path, run: Runner, *, quick: bool = False, reuse: bool = False,
             settings: DemoSettings | None = None) -> Path:
    """Run every step (see the module docstring) and write OUT/report; returns the report.md path.

    `run(argv)` executes one `objdepth` command line in-process and returns its exit status.
    """
    start = time.time()
    out = Path(out)
    s = settings or (QUICK if quick else DemoSettings())
    lay = Layout(out, s)
    if not reuse and any(p.exists() for p in (lay.data, lay.objnet, *map(lay.run, MODELS))):
        raise DemoError(f"{out} holds an earlier demo run; pass --reuse to reuse its drives and checkpoints "
                        "(interrupted training resumes), or choose another --out")
    if not s.train_config:
        s = replace(s, train_config=str(quick_config(out / "config" / "train_quick.yaml")))
    domain = _domain_id()
    steps = plan(lay, s, domain)
    fresh: set[Path] = set()
    load = [os.getloadavg()[0]]
    replay: dict[str, Any] = {}
    lane = Lane()  # the ObjectNet lane (steps with `background`)
    pending: dict[Path, Step] = {}  # output -> the lane step writing it

    def wait_for(paths: list[Path]) -> None:
        needed: list[Step] = []
        for st in (pending[p] for p in paths if p in pending):
            if not any(st is n for n in needed):
                needed.append(st)
        for st in needed:
            lane.wait(st)
            for p in st.outputs:
                pending.pop(p)
            _say(f"  (in the ObjectNet lane) {st.name}: done in {st.seconds:.1f} s")

    try:
        for k, step in enumerate(steps, 1):
            if not step.background:  # a lane step's inputs are earlier steps of the demo or of its own lane
                wait_for(step.inputs)
            if not _prepare(step, reuse, fresh):
                step.status = "reused"
                _say(f"[demo {k}/{len(steps)}] {step.name}: reused from the earlier run")
                continue
            _say(f"[demo {k}/{len(steps)}] {step.name}\n  {step.commands()[0]}")
            if step.background:
                log = out / "logs" / f"{k:02d}_{step.argv[0]}.log"
                lane.add(step, log)
                pending.update(dict.fromkeys(step.outputs, step))
                _say(f"  in the ObjectNet lane, a child process beside the demo's own steps; its output: {log}")
                step.status = "ran"
                fresh.update(step.outputs)
                continue
            t0 = time.perf_counter()
            if step.argv:
                _run_step(step, run)
            else:
                replay = replay_through_node(lay.checkpoint(lay.run("full")), lay.test[0], lay.replay,
                                             rate=s.replay_rate, queue=s.test_frames + 10, domain_id=domain,
                                             device=s.device)
                if replay["recorded"]:
                    replay.update(compare_recordings(lay.replay, lay.pred("full", lay.test[0])))
                step.note = f"{replay['recorded']} of {replay['played_images']} frames recorded"
            step.seconds = time.perf_counter() - t0
            step.rss_mb = resident_mb()
            step.status = "ran"
            fresh.update(step.outputs)
            load.append(os.getloadavg()[0])
            _say(f"  done in {step.seconds:.1f} s{f' ({step.note})' if step.note else ''}")
        wait_for(list(pending))
        lane.close()
    except BaseException:
        lane.stop()
        raise
    wall = time.time() - start
    summary = {"quick": quick, "reuse": reuse, "settings": asdict(s), "wall_s": wall, "cpu_count": os.cpu_count(),
               "load_average": {"min": min(load), "max": max(load)}, "replay": replay, "ros_domain_id": domain,
               "steps": [{"name": st.name, "commands": st.commands(), "status": st.status, "seconds": st.seconds,
                          "rss_mb": st.rss_mb, "note": st.note} for st in steps]}
    report = write_report(lay, s, steps, summary)
    _say(f"[demo] finished in {wall / 60:.1f} min: {report} (and report.html)")
    return report


def load_summary(report_dir: str | Path) -> dict[str, Any]:
    """The demo.json a run wrote next to its report."""
    return json.loads((Path(report_dir) / "demo.json").read_text())
