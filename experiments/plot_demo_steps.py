"""How the demo's depth models improve with training steps: abs rel on the demo's test drives against the
depth steps each model has had (the baseline's own; the full model's = the baseline's + its fine-tuning).

Each point is one run of the demo's recipe: a finished `objdepth demo` folder (its report/eval/) or an
`experiments/demo_recipe.sh` folder, given as BASE+FT=FOLDER.

    .venv/bin/python experiments/plot_demo_steps.py --out docs/figures/demo_steps.png \
        600+300=runs/demo3 1000+400=runs/demo6 1100+500=runs/demo_recipe/b1100_f500
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def depth_json(folder: Path, model: str) -> dict:
    """The `objdepth eval depth` JSON of `model` in a demo folder or a demo_recipe.sh folder."""
    for path in (folder / "report" / "eval" / model / "depth.json", folder / f"{model}_depth.json"):
        if path.is_file():
            return json.loads(path.read_text())
    raise SystemExit(f"plot_demo_steps: {folder} holds no depth evaluation of '{model}' (report/eval/{model}/"
                     f"depth.json or {model}_depth.json)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("points", nargs="+", metavar="BASE+FT=FOLDER")
    ap.add_argument("--out", required=True)
    ap.add_argument("--constant", type=float, default=0.55, help="abs rel of a constant depth (reference line)")
    args = ap.parse_args()
    rows = []
    for point in args.points:
        steps, _, folder = point.partition("=")
        base, _, ft = steps.partition("+")
        rows.append((int(base), int(ft), depth_json(Path(folder), "baseline"), depth_json(Path(folder), "full")))
    rows.sort(key=lambda r: r[0] + r[1])
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot([b for b, _, _, _ in rows], [r["median_scaled"]["abs_rel"] for _, _, r, _ in rows], "s--",
            label="baseline (Monodepth2), median-scaled")
    ax.plot([b + f for b, f, _, _ in rows], [r["median_scaled"]["abs_rel"] for _, _, _, r in rows], "o-",
            label="full, median-scaled")
    ax.plot([b + f for b, f, _, _ in rows], [r["unscaled"]["abs_rel"] for _, _, _, r in rows], "o-",
            label="full, metric (no scaling)")
    for b, f, _, full in rows:
        ax.annotate(f"{b}+{f}", (b + f, full["unscaled"]["abs_rel"]), textcoords="offset points", xytext=(4, 4),
                    fontsize=7)
    ax.axhline(args.constant, color="0.5", ls=":", lw=1, label=f"a constant depth ({args.constant})")
    ax.axhline(0.30, color="tab:green", ls="--", lw=0.8, label="targets: metric 0.30, median-scaled 0.25")
    ax.axhline(0.25, color="tab:green", ls="--", lw=0.8)
    ax.set_xlabel("depth training steps (full: baseline + fine-tuning)")
    ax.set_ylabel("abs rel, demo test drives")
    ax.set_ylim(0.15, 0.6)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=130)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
