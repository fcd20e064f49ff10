"""Plot learning curves of `experiments/depth_diagnosis.py` runs side by side (one PNG).

    .venv/bin/python experiments/plot_curves.py --out docs/figures/diagnosis.png \
        "Monodepth2 start=runs/diag/A_md2.json" "forward_init 0.05=runs/diag/V3_fwd.json" \
        "ground-truth poses=runs/diag/B_gtpose.json"

Panels: median-scaled abs rel (with the constant-depth score as a dashed line when given), the cosine
between PoseNet's translation and the true one, and the spread of the prediction (std of log depth).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="LABEL=RUN.json")
    ap.add_argument("--out", required=True)
    ap.add_argument("--constant", type=float, help="abs rel of a constant depth on the same frames")
    ap.add_argument("--gt-spread", type=float, help="std of log depth of the ground truth")
    args = ap.parse_args()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for i, spec in enumerate(args.runs):
        label, path = spec.split("=", 1)
        curve = json.loads(Path(path).read_text())["curve"]
        run = json.loads(Path(path).read_text())["args"]
        steps = [r["step"] for r in curve]
        style = {"marker": "o", "ms": 3, "label": label, "color": f"C{i}"}
        axes[0].plot(steps, [r["abs_rel_median_scaled"] for r in curve], **style)
        if "translation_cos" in curve[-1] and run.get("pose") != "gt":  # PoseNet is not used with gt poses
            axes[1].plot(steps, [r["translation_cos"] for r in curve], **style)
        axes[2].plot(steps, [r["log_depth_std"] for r in curve], **style)
    if args.constant:
        axes[0].axhline(args.constant, ls="--", c="grey", label="constant depth")
    if args.gt_spread:
        axes[2].axhline(args.gt_spread, ls="--", c="grey", label="ground truth")
    titles = ("abs rel, median-scaled (test drives)", "cos(PoseNet translation, true translation)",
              "spread: std of log depth")
    for ax, title in zip(axes, titles):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylim(bottom=0)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
