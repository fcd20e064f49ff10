"""Plot logged training metrics of several run folders side by side against steps (one PNG, a panel per key).

    .venv/bin/python experiments/plot_run_metrics.py --out docs/figures/anchor_saturation.png \
        --keys depth/saturated scale/median_ratio --smooth 3 \
        "shipped=runs/demo_road/full" "anchored=runs/a01/full"

Each run folder's `metrics.jsonl` (what `objdepth train` logs every `log_every` steps) gives the points;
`--smooth N` takes a running mean over N logged points, since one batch of four is noisy.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read_metrics(run: Path, key: str) -> tuple[np.ndarray, np.ndarray]:
    """Steps and values of `key` in RUN/metrics.jsonl (rows without the key are skipped)."""
    path = run / "metrics.jsonl"
    if not path.is_file():
        raise SystemExit(f"{path} does not exist: give run folders of `objdepth train`")
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    rows = [r for r in rows if key in r]
    return np.array([r["step"] for r in rows]), np.array([r[key] for r in rows], dtype=float)


def running_mean(values: np.ndarray, n: int) -> np.ndarray:
    if n <= 1 or len(values) < n:
        return values
    kernel = np.ones(n) / n
    head = [values[:i + 1].mean() for i in range(n - 1)]
    return np.concatenate([head, np.convolve(values, kernel, mode="valid")])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="LABEL=RUN_FOLDER")
    ap.add_argument("--keys", nargs="+", required=True, help="metrics.jsonl keys, one panel each")
    ap.add_argument("--smooth", type=int, default=1, help="running mean over this many logged points")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    runs = []
    for spec in args.runs:
        label, sep, folder = spec.partition("=")
        if not sep:
            raise SystemExit(f"'{spec}': give runs as LABEL=RUN_FOLDER")
        runs.append((label, Path(folder)))
    fig, axes = plt.subplots(1, len(args.keys), figsize=(5.2 * len(args.keys), 4.2), squeeze=False)
    for ax, key in zip(axes[0], args.keys):
        for label, folder in runs:
            steps, values = read_metrics(folder, key)
            ax.plot(steps, running_mean(values, args.smooth), label=label)
        ax.set_xlabel("step")
        ax.set_title(key)
        ax.grid(alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(3, len(labels)), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.06 * ((len(labels) + 2) // 3), 1, 1))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
