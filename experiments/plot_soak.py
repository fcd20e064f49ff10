"""The node's RSS and end-to-end latency over a `bench/bench_soak.py` run (the figure in docs/node.md).

    python experiments/plot_soak.py --json docs/bench_soak_real_online.json --out docs/figures/soak_real_online.png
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
    parser.add_argument("--json", type=Path, required=True, help="bench_soak.py --json output (one run)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    run = json.loads(args.json.read_text())
    if isinstance(run, list):
        raise SystemExit(f"{args.json} holds {len(run)} runs; plot one (a soak with one --size and --transport)")
    if not run.get("latency_series_odom"):
        raise SystemExit(f"{args.json} has no latency series (made by an older bench_soak.py)")
    rss = np.asarray(run["rss_mb"]["samples"])
    lat = np.asarray(run["latency_series_odom"])
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7.5, 4.8), sharex=True)
    top.plot(rss[:, 0] / 60, rss[:, 1], lw=1.2, color="tab:blue")
    half = rss[rss[:, 0] >= rss[-1, 0] / 2]
    slope = run["rss_mb"]["slope_mb_per_min_second_half"]
    if slope is not None and len(half) >= 3:
        fit = np.polyfit(half[:, 0] / 60, half[:, 1], 1)
        top.plot(half[:, 0] / 60, np.polyval(fit, half[:, 0] / 60), "--", color="tab:red", lw=1,
                 label=f"second half: {slope:+.3f} MB/min")
        top.legend(fontsize=8)
    top.set_ylabel("node RSS (MB)")
    w, h = run["size"]
    what = f"{w}x{h} {run['transport']}, {run['rate_hz']:g} Hz + {run['burst'][0]:g} Hz bursts"
    top.set_title(what + (", online fine-tuning" if run.get("online_finetune") else ""), fontsize=9)
    t = lat[:, 0] / 60
    bottom.plot(t, lat[:, 2], lw=1, label="p50")
    bottom.plot(t, lat[:, 3], lw=1, label="p99")
    bottom.plot(t, lat[:, 4], lw=0.8, color="0.4", label="max")
    bottom.axhline(1500, color="tab:red", lw=0.8, ls=":", label="1.5 s")
    bottom.set_ylabel("~/odom end-to-end (ms)\nper 10 s window")
    bottom.set_xlabel("minutes")
    bottom.legend(fontsize=7, ncol=4)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(args.out)


if __name__ == "__main__":
    main()
