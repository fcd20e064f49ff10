"""One learning curve for a training continued over several runs (each started with `--init` from the last).

Reads every run folder's metrics.jsonl (`objdepth train --val`), shifts each run's steps by the steps of
the runs before it, and plots the validation abs rel (median-scaled, and unscaled where the model is
metric) and the spread of the prediction (std of log depth), with a dashed line at every restart.

    .venv/bin/python experiments/plot_segments.py --out docs/figures/baseline_10k_curve.png \
        runs/table2_gt/baseline runs/table2_det_init3000/baseline runs/table2_baseline10k/baseline
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
from table2 import learning_curve, trained_steps  # this folder (run as a script)

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run folders, in training order")
    ap.add_argument("--out", required=True)
    ap.add_argument("--title", default="")
    args = ap.parse_args()
    fig, (ax_rel, ax_std) = plt.subplots(1, 2, figsize=(11, 3.6))
    offset = 0
    steps, scaled, spread = [], [], []
    for run in map(Path, args.runs):
        curve = learning_curve(run)
        steps += [offset + step for step in curve["step"]]
        scaled += curve["abs_rel_median_scaled"]
        spread += curve["log_std"]
        offset += trained_steps(run)
        for ax in (ax_rel, ax_std):
            ax.axvline(offset, color="0.7", ls="--", lw=0.8)
    ax_rel.plot(steps, scaled, "o-", ms=3)
    ax_rel.set(xlabel="step", ylabel="val abs rel, median-scaled", title=args.title or "validation")
    ax_std.plot(steps, spread, "o-", ms=3, color="C1")
    ax_std.set(xlabel="step", ylabel="std of log depth (prediction)")
    for ax in (ax_rel, ax_std):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
