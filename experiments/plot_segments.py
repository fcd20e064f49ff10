"""Learning curves of trainings continued over several runs (each started with `--init` from the last).

Reads every run folder's metrics.jsonl (`objdepth train --val`), shifts each run's steps by the steps of
the runs before it, and plots the validation abs rel (median-scaled, and unscaled dotted where the model
is metric) and the spread of the prediction (std of log depth), with a dashed line at every restart. One
series (run folders in training order), or several as LABEL=RUN,RUN,... side by side:

    .venv/bin/python experiments/plot_segments.py --out docs/figures/baseline_10k_curve.png \
        runs/table2_gt/baseline runs/table2_det_init3000/baseline runs/table2_baseline10k/baseline
    .venv/bin/python experiments/plot_segments.py --out docs/figures/table2_7k_curves.png \
        full=runs/table2_gt/baseline,runs/table2_det_init3000_20drives/full,runs/table2_7k_full/full \
        baseline=runs/table2_gt/baseline,runs/table2_det_init3000/baseline,runs/table2_7k_baseline/baseline
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
from table2 import learning_curve, trained_steps  # this folder (run as a script)

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

METRIC_BELOW = 0.9  # a scale-free model scores unscaled abs rel near 1: unscaled points are drawn only below


def parse_series(items: list[str]) -> list[tuple[str, list[Path]]]:
    """Plain run folders: one unlabelled series; LABEL=RUN,RUN,...: one series each."""
    if all("=" not in item for item in items):
        return [("", [Path(item) for item in items])]
    series = []
    for item in items:
        label, sep, runs = item.partition("=")
        if not sep or not label or not runs:
            raise SystemExit(f"plot_segments.py: '{item}' is not LABEL=RUN[,RUN...]; give every series that way")
        series.append((label, [Path(run) for run in runs.split(",")]))
    return series


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run folders in training order, or LABEL=RUN,RUN,... per series")
    ap.add_argument("--out", required=True)
    ap.add_argument("--title", default="")
    args = ap.parse_args()
    fig, (ax_rel, ax_std) = plt.subplots(1, 2, figsize=(11, 3.6))
    series = parse_series(args.runs)
    restarts: set[int] = set()
    for k, (label, runs) in enumerate(series):
        offset = 0
        steps, scaled, unscaled, spread = [], [], [], []
        for run in runs:
            curve = learning_curve(run)
            steps += [offset + step for step in curve["step"]]
            scaled += curve["abs_rel_median_scaled"]
            unscaled += curve["abs_rel"]
            spread += curve["log_std"]
            offset += trained_steps(run)
            restarts.add(offset)
        colour = f"C{k}"
        ax_rel.plot(steps, scaled, "o-", ms=3, color=colour, label=f"{label} median-scaled".strip())
        metric = [v if v is not None and v < METRIC_BELOW else float("nan") for v in unscaled]
        if any(v == v for v in metric):  # some point is metric (nan != nan)
            ax_rel.plot(steps, metric, "s:", ms=3, color=colour, label=f"{label} unscaled (metric)".strip())
        ax_std.plot(steps, spread, "o-", ms=3, color=colour, label=label or None)
    for ax in (ax_rel, ax_std):
        for step in sorted(restarts):
            ax.axvline(step, color="0.7", ls="--", lw=0.8)
        ax.grid(alpha=0.3)
    ax_rel.set(xlabel="step", ylabel="val abs rel", title=args.title or "validation")
    ax_std.set(xlabel="step", ylabel="std of log depth (prediction)")
    ax_rel.legend(fontsize=8)
    if any(label for label, _ in series):
        ax_std.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
