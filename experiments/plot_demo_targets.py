"""The demo's targets (issue 28) against its wall time and its depth steps: one point per `objdepth demo` run.

Panels: the full model's median-scaled and unscaled abs rel and the baseline's median-scaled; how much lower
the full model's median-scaled abs rel on moving pixels is than the baseline's; each against the run's wall
minutes and against its depth steps (baseline + fine-tuning). The targets are drawn as dashed lines.

    .venv/bin/python experiments/plot_demo_targets.py --out docs/figures/demo_targets.png \
        "400/1100/500 sequential=runs/demo_before" "600/1300/600=runs/demo_final" "800/1400/600=runs/demo_lanes@16.1"

A point is LABEL=FOLDER, or LABEL=FOLDER@MINUTES where the folder's demo.json does not hold the whole run's
wall time (a run finished with --reuse). The steps come from demo.json's settings.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

TARGETS = {"full, median-scaled": 0.22, "full, unscaled": 0.25, "baseline, median-scaled": 0.30}
MOVERS_TARGET = 25.0  # % below the baseline


def run_point(spec: str) -> dict:
    label, _, rest = spec.partition("=")
    folder, _, minutes = rest.partition("@")
    root = Path(folder)
    summary = json.loads((root / "report" / "demo.json").read_text())

    def depth(model: str) -> dict:
        return json.loads((root / "report" / "eval" / model / "depth.json").read_text())

    full, base = depth("full"), depth("baseline")
    s = summary["settings"]
    moving_full = full["moving"]["median_scaled"]["abs_rel"]
    moving_base = base["moving"]["median_scaled"]["abs_rel"]
    return {"label": label, "minutes": float(minutes) if minutes else summary["wall_s"] / 60,
            "steps": s["depth_steps"] + s["finetune_steps"],
            "full, median-scaled": full["median_scaled"]["abs_rel"], "full, unscaled": full["unscaled"]["abs_rel"],
            "baseline, median-scaled": base["median_scaled"]["abs_rel"],
            "movers": 100 * (1 - moving_full / moving_base)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("points", nargs="+", metavar="LABEL=FOLDER[@MINUTES]")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    rows = [run_point(p) for p in args.points]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    for col, (x, xlabel) in enumerate((("minutes", "demo wall time (min, 2 idle AVX2 cores)"),
                                       ("steps", "depth steps: baseline + fine-tuning"))):
        ax = axes[0, col]
        for k, (name, target) in enumerate(TARGETS.items()):
            colour = f"C{k}"
            ax.plot([r[x] for r in rows], [r[name] for r in rows], "o", color=colour, label=name)
            ax.axhline(target, color=colour, ls="--", lw=0.8)
        ax.set_ylabel("abs rel (held-out synthetic drives)")
        ax = axes[1, col]
        ax.plot([r[x] for r in rows], [r["movers"] for r in rows], "o", color="C3")
        ax.axhline(MOVERS_TARGET, color="C3", ls="--", lw=0.8, label="target: 25 % below the baseline")
        ax.set_ylabel("moving pixels: full below baseline (%)")
        ax.set_xlabel(xlabel)
        for r in rows:
            axes[1, col].annotate(r["label"], (r[x], r["movers"]), fontsize=7, xytext=(4, 4),
                                  textcoords="offset points")
            axes[0, col].annotate(r["label"], (r[x], r["full, median-scaled"]), fontsize=7, xytext=(4, -10),
                                  textcoords="offset points")
        if x == "minutes":
            for ax in axes[:, col]:
                ax.axvline(15.0, color="grey", ls=":", lw=0.8)
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].legend(fontsize=8)
    fig.suptitle("objdepth demo: the issue's targets against time and steps (labels: ObjectNet / baseline / "
                 "fine-tuning steps)", fontsize=10)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    for r in rows:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
