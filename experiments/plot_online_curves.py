"""Overlay the loss curves of several `experiments/online_real.py` runs (running mean over one loop).

    python experiments/plot_online_curves.py --runs runs/online/a runs/online/b --labels A B --out curves.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=Path, nargs="+", required=True)
    parser.add_argument("--labels", nargs="+", required=True)
    parser.add_argument("--window", type=int, default=38, help="running-mean window (steps): one loop")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    if len(args.labels) != len(args.runs):
        raise SystemExit("give one --labels entry per --runs folder")
    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    for run, label in zip(args.runs, args.labels, strict=True):
        d = json.loads((run / "online.json").read_text())
        frame = np.array([c["frame"] for c in d["curve"]])
        loss = np.array([c["loss"] for c in d["curve"]])
        k = min(args.window, len(loss))
        mean = np.convolve(loss, np.ones(k) / k, mode="valid")
        med = d["eval"]["median_scaled"]["abs_rel"]
        ax.plot(frame[k - 1:], mean, lw=1.2, label=f"{label}: frames 40-77 abs rel {med:.3f}")
    ax.set_xlabel("frame of the looped stream (real frames 0-39, 5 loops)")
    ax.set_ylabel(f"training-window loss, mean of {args.window}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)


if __name__ == "__main__":
    main()
