"""Online fine-tuning on a real stream, as the node runs it, then scored on held-out real frames.

The node's loop without ROS: each frame of the adaptation range (e.g. real frames 0-39, looped) goes through
`runtime.Perception`; after each frame the window is offered to `runtime.OnlineAdapter` and verified weights
are taken over between frames, exactly as `ros.node` does (node.py: `take_weights` before, `offer` after a
frame). The one difference is timing: here the adapter steps once per frame in the same thread (its
`step`, including held-back windows' validation), where the node's worker thread steps as often as the CPU
allows; the steps taken and rolled back are counted either way. The stamps keep advancing across loops
(10 Hz), so the runtime sees one long drive.

At the end the adapter's checkpoint (validated weights, with the untouched ObjectNet) is written, and
`experiments/real_frames.py` scores it on the evaluation range (default 40-77, never adapted on). The loss
per step and the held-back validations go to OUT/online.json and OUT/loss.png.

    python experiments/online_real.py --checkpoint runs/demo/full/checkpoints/last.pt \\
        --raw bags/kitti_real_raw --adapt 0-39 --loops 5 --out runs/online_real
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import matplotlib
import yaml

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from objdepth_ros.atomic import write_text  # noqa: E402
from objdepth_ros.kitti.calib import read_raw_calibration  # noqa: E402
from objdepth_ros.runtime.adapter import AdapterConfig, OnlineAdapter  # noqa: E402
from objdepth_ros.runtime.perception import Perception, PerceptionConfig  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_frames  # noqa: E402  (experiments/real_frames.py)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--raw", type=Path, required=True)
    parser.add_argument("--adapt", type=real_frames.frame_range, default=real_frames.frame_range("0-39"))
    parser.add_argument("--eval", type=str, default="40-77")
    parser.add_argument("--loops", type=int, default=5)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="online_finetune keys, e.g. lr=1e-4 holdout_every=5 (default: AdapterConfig's)")
    parser.add_argument("--scale-source", choices=("depth", "motion", "ground"), default=None)
    args = parser.parse_args(argv)
    overrides = {}
    for item in args.set:
        key, _, value = item.partition("=")
        overrides[key] = yaml.safe_load(value)  # AdapterConfig.from_dict checks the keys and types
    cfg = dataclasses.replace(AdapterConfig.from_dict(overrides), enabled=True)
    if set(args.adapt) & set(real_frames.frame_range(args.eval)):
        raise SystemExit("the adaptation and evaluation ranges overlap: a score on adapted frames is not a result")

    drive = real_frames.find_drive(args.raw)
    K = read_raw_calibration(drive.parent).K(real_frames.CAMERA)
    pcfg = PerceptionConfig(**({"scale_source": args.scale_source} if args.scale_source else {}))
    perception = Perception.from_checkpoint(args.checkpoint, pcfg)
    adapter = OnlineAdapter(perception.models, cfg)
    images = {i: real_frames.read_image(drive, i) for i in args.adapt}
    curve, n, t0 = [], 0, time.perf_counter()
    for loop in range(args.loops):
        if loop:
            perception.reset(odometry=False)  # the loop jumps back: a new window, as a bag loop does in the node
        for i in args.adapt:
            weights = adapter.take_weights()
            if weights is not None:
                perception.load_weights(weights)
            perception.process(1_600_000_000_000_000_000 + n * real_frames.FRAME_DT_NS, images[i], K.copy(),
                               "camera")
            n += 1
            adapter.offer(list(perception.window))
            window, adapter._offer = adapter._offer, None
            if window is not None:
                r = adapter.step(window)
                if r is not None:
                    curve.append({"frame": n, "loop": loop, "loss": r.loss, "accepted": r.accepted,
                                  "validations": adapter.validations,
                                  "validation_rollbacks": adapter.validation_rollbacks})
    seconds = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    ckpt = adapter.save(args.out / "online.pt")
    real_frames.main(["--checkpoint", str(ckpt), "--raw", str(args.raw), "--frames", args.eval,
                      "--out", str(args.out / "eval"), "--no-sheet",
                      *(["--scale-source", args.scale_source] if args.scale_source else [])])
    result = json.loads((args.out / "eval" / "real_frames.json").read_text())
    summary = {"config": dataclasses.asdict(cfg), "frames_seen": n, "seconds": seconds, "status": adapter.status(),
               "curve": curve, "eval": {k: result["model"][k] for k in ("unscaled", "median_scaled", "median_ratio")}}
    write_text(args.out / "online.json", json.dumps(summary, indent=1))
    fig, ax = plt.subplots(figsize=(7, 3.2))
    ax.plot([c["frame"] for c in curve], [c["loss"] for c in curve], lw=0.8, label="training-window loss")
    rb = [c["frame"] for c in curve if not c["accepted"]]
    if rb:
        ax.plot(rb, [c["loss"] for c in curve if not c["accepted"]], "rx", label="divergence rollback")
    ax.set_xlabel("frame of the looped stream")
    ax.set_ylabel("loss")
    ax.legend(fontsize=8)
    ax.set_title(f"online fine-tuning on real frames {args.adapt[0]}-{args.adapt[-1]} x{args.loops}", fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out / "loss.png", dpi=110)
    print(f"online: {adapter.steps} verified steps, {adapter.rollbacks} rollbacks, {adapter.validations} validations "
          f"({adapter.validation_rollbacks} rolled back), {adapter.skipped_static} standing windows skipped, "
          f"{seconds:.0f} s")


if __name__ == "__main__":
    main()
