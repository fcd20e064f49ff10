"""The demo's report: OUT/report/report.md and report.html from the evaluation JSON, training logs and figures.

One list of blocks (headings, paragraphs, tables, figures, code) renders to both Markdown and HTML, so the
two always say the same. Every file is written atomically.
"""

from __future__ import annotations

import html
import json
import math
import os
import re
import shlex
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_path, write_text
from ..resources import ResourceError, share_dir

DEPTH_COLUMNS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
LABELS = {"baseline": "baseline (Monodepth2)", "full": "full (objects + scale loss + joint)"}


def _num(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}"


# an absolute path in a command line: a quoted token, or one that starts the line, follows a blank or an '='
# (`-p checkpoint:=/x`); ROS topic names (`/camera/image_raw`) look alike and are told apart in portable_command
_ABSOLUTE = re.compile(r"'(/[^']*)'|(?<![^\s=])(/[^\s'\"]*)")


def _within(path: Path, root: Path | None) -> str | None:
    """`path` relative to `root` as a POSIX string, or None when it is not inside it."""
    if root is None:
        return None
    try:
        return Path(os.path.normpath(path)).relative_to(root).as_posix()
    except ValueError:
        return None


def portable_command(command: str, cwd: Path, share: Path | None) -> str:
    """`command` with no absolute path of this machine, so that it can be pasted on another one.

    Files of the installed share folder become `$(objdepth share config/...)` (wherever the package is
    installed there); other paths of this machine become relative to `cwd`, the folder the demo ran in. A
    path counts as this machine's when it lies under `cwd` or `share` or its first folder exists here: ROS
    topic names (`/camera/image_raw`) keep their leading slash.
    """
    cwd, share = Path(os.path.normpath(cwd)), (Path(os.path.normpath(share)) if share else None)

    def rewrite(match: re.Match) -> str:
        text = match.group(1) if match.group(1) is not None else match.group(2)
        path = Path(text)
        shared = _within(path, share)
        if shared:
            return f"$(objdepth share {shlex.quote(shared)})"
        inside = _within(path, cwd)
        if inside is None and not (len(path.parts) > 1 and Path(path.parts[0], path.parts[1]).exists()):
            return match.group(0)  # not a path of this machine: a ROS name
        return shlex.quote(inside if inside is not None else os.path.relpath(path, cwd))

    return _ABSOLUTE.sub(rewrite, command)


def _share_or_none() -> Path | None:
    try:
        return share_dir()
    except ResourceError:
        return None


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


class Doc:
    """Blocks: ('h', level, text) ('p', text) ('table', header, rows) ('img', path, caption) ('code', text)."""

    def __init__(self, root: Path):
        self.root = root
        self.blocks: list[tuple] = []

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", level, text))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def table(self, header: list[str], rows: list[list[str]]) -> None:
        self.blocks.append(("table", header, rows))

    def img(self, path: Path, caption: str) -> None:
        if path.is_file():
            self.blocks.append(("img", os.path.relpath(path, self.root), caption))

    def code(self, text: str) -> None:
        self.blocks.append(("code", text))

    def markdown(self) -> str:
        def md(text: str) -> str:  # '*' would start emphasis, '|' end a table cell
            return text.replace("*", "\\*").replace("|", "\\|")

        out = []
        for b in self.blocks:
            if b[0] == "h":
                out.append(f"{'#' * b[1]} {md(b[2])}")
            elif b[0] == "p":
                out.append(md(b[1]))
            elif b[0] == "table":
                out.append("\n".join(["| " + " | ".join(map(md, b[1])) + " |", "|" + " --- |" * len(b[1])]
                                     + ["| " + " | ".join(map(md, r)) + " |" for r in b[2]]))
            elif b[0] == "img":
                out.append(f"![{md(b[2])}]({b[1]})\n\n*{md(b[2])}*")
            else:
                out.append(f"```\n{b[1]}\n```")
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        e = html.escape
        out = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{e(title)}</title><style>"
               "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
               "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:3px 8px;"
               "text-align:right}th{background:#eee}td:first-child{text-align:left}"
               "pre{background:#f4f4f4;padding:8px;overflow-x:auto}img{max-width:100%}"
               "figcaption{font-style:italic;color:#444}</style></head><body>"]
        for b in self.blocks:
            if b[0] == "h":
                out.append(f"<h{b[1]}>{e(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                out.append(f"<p>{e(b[1]).replace('`', '')}</p>")
            elif b[0] == "table":
                head = "".join(f"<th>{e(c)}</th>" for c in b[1])
                rows = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in b[2])
                out.append(f"<table><tr>{head}</tr>{rows}</table>")
            elif b[0] == "img":
                out.append(f"<figure><img src='{e(b[1])}' alt='{e(b[2])}'><figcaption>{e(b[2])}</figcaption></figure>")
            else:
                out.append(f"<pre>{e(b[1])}</pre>")
        return "\n".join(out) + "</body></html>\n"


def scale_curve(runs: dict[str, Path], path: Path) -> dict[str, float | None]:
    """Plot med(D*)/med(D) over training steps per run (paper Fig. 5); returns each run's last value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..train.run import RunFolder

    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    last: dict[str, float | None] = {}
    for name, run in runs.items():
        rows = [m for m in RunFolder(run).read_metrics() if math.isfinite(m.get("scale/median_ratio", math.nan))]
        last[name] = rows[-1]["scale/median_ratio"] if rows else None
        if rows:
            ax.plot([m["step"] for m in rows], [m["scale/median_ratio"] for m in rows], ".-", label=LABELS[name])
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="metric scale")
    ax.set_xlabel("training step")
    ax.set_ylabel("med(D*) / med(D)")
    ax.set_title("scale of the predicted depth during training")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return last


def collapse_verdict(results: dict[str, dict]) -> str:
    """One sentence per model: did its depth network collapse to a (nearly) constant depth? The first thing to
    know about a depth model, since a collapsed one still scores plausible-looking median-scaled numbers."""
    parts = []
    for model, r in results.items():
        s = r.get("spread")
        if not s:
            continue
        verdict = "COLLAPSED to a nearly constant depth" if s["constant"] else "not collapsed"
        parts.append(f"{LABELS[model]}: {verdict} (std of log depth per image {s['pred_log_std']:.2f}, "
                     f"ground truth {s['gt_log_std']:.2f})")
    return "Depth spread on the held-out drives: " + "; ".join(parts) + "." if parts else ""


def _depth_tables(doc: Doc, results: dict[str, dict]) -> None:
    rows = []
    for model, r in results.items():
        for key, label in (("unscaled", "none (metric)"), ("median_scaled", "per-image median")):
            rows.append([LABELS[model], label, *(_num(r[key][c]) for c in DEPTH_COLUMNS),
                         _num(r["median_ratio"]["median"])])
    doc.table(["model", "scaling", *DEPTH_COLUMNS, "med(D*)/med(D)"], rows)
    rows = []
    for model, r in results.items():
        cells = []
        for part in ("moving", "static"):
            block = r.get(part)
            cells += [_num(block["unscaled"]["abs_rel"]), _num(block["unscaled"]["rmse"])] if block else ["-", "-"]
        rows.append([LABELS[model], *cells])
    doc.table(["model", "moving abs_rel", "moving rmse", "static abs_rel", "static rmse"], rows)


def _odom_table(doc: Doc, results: dict[str, dict]) -> None:
    rows = [[LABELS[m], f"{_num(r['snippet_ate']['mean'], 4)} ± {_num(r['snippet_ate']['std'], 4)}", _num(r["ate"]),
             _num(r["rte_percent"], 2), _num(r["scale_ratio"])] for m, r in results.items()]
    doc.table(["model", "snippet ATE (m, scale aligned)", "ATE (m, unscaled)", "RTE %", "scale (pred / true distance)"],
              rows)


def _objects_table(doc: Doc, result: dict) -> None:
    """AP|R40 at the KITTI overlaps (0.7 for cars) and, where evaluated, at the loose 0.5 for BEV and 3D."""
    rows = []
    loose = result.get("loose", {}).get("classes", {})
    for cls, entry in result["classes"].items():
        cells = [(entry, m) for m in ("bbox", "bev", "3d", "aos")] + [(loose.get(cls, {}), m) for m in ("bev", "3d")]
        for source, metric in cells:
            if metric in source:
                iou = source.get("min_overlap", {}).get("bbox" if metric == "aos" else metric)
                rows.append([cls, metric, "-" if iou is None else f"{iou:g}",
                             *(_num(source[metric]["AP40"][d], 2) for d in ("easy", "moderate", "hard"))])
    doc.table(["class", "metric", "IoU", "AP|R40 easy", "moderate", "hard"], rows)


def _seeds(seeds: tuple[int, ...]) -> str:
    return ", ".join(map(str, seeds))


def write_report(lay, settings, steps, summary: dict[str, Any]) -> Path:
    """Write report.md, report.html, demo.json and the scale figure into `lay.report`; returns report.md."""
    from ..evaluation import report as tables

    root = lay.report
    doc = Doc(root)
    mode = "quick (test-suite) mode" if summary["quick"] else "full mode"
    doc.h(1, "objdepth demo report")
    w, h = settings.size
    reused = sum(st.status == "reused" for st in steps)
    when = f", {reused} of {len(steps)} steps reused from an earlier run (their time is not included)" if reused else ""
    doc.p(f"Run in {mode} in {summary['wall_s'] / 60:.1f} min{when} on {summary['cpu_count']} CPU cores "
          f"(load average {summary['load_average']['min']:.1f} to {summary['load_average']['max']:.1f} during the run; "
          "the machine may have been shared, so times are indicative). "
          f"Synthetic drives at {w}x{h}: {len(settings.train_seeds)} for training (seeds "
          f"{_seeds(settings.train_seeds)}, {settings.train_frames} frames each)"
          + (f" and {len(settings.object_seeds)} more for ObjectNet alone (seeds "
             f"{_seeds(settings.object_seeds)})" if settings.object_seeds else "") + ", "
          f"{len(settings.test_seeds)} held out for testing (seeds {_seeds(settings.test_seeds)}, "
          f"{settings.test_frames} frames each). ObjectNet pretrained {settings.objects_steps} steps at lr "
          f"{settings.objects_lr:g}"
          + (f" on random crops {settings.objects_crop_width} px wide" if settings.objects_crop_width else "")
          + "; the baseline "
          f"trained {settings.depth_steps} steps, then fine-tuned with objects for {settings.finetune_steps} steps "
          f"into the full model, both with {Path(settings.train_config).name}. Short schedules: "
          "these numbers show the system working end to end, not the paper's converged results.")
    depth = {m: r for m in ("baseline", "full") if (r := _load(lay.eval_json(m, "depth")))}
    odom = {m: r for m in ("baseline", "full") if (r := _load(lay.eval_json(m, "odom")))}
    objects = _load(lay.eval_json("full", "objects"))
    if depth:
        doc.p(collapse_verdict(depth))
    if depth:
        doc.h(2, "Depth on the held-out drives")
        doc.p(f"Eigen protocol (crop, 80 m cap), {next(iter(depth.values()))['frames']} frames. 'none (metric)' "
              "uses the predicted depth as it is: only a method that recovers metric scale does well there.")
        _depth_tables(doc, depth)
    if odom:
        doc.h(2, "Ego-motion on the held-out drives")
        _odom_table(doc, odom)
    if objects:
        doc.h(2, "3D objects (full model: ObjectNet after joint fine-tuning)")
        _objects_table(doc, objects)
    doc.h(2, "Scale during training")
    last = scale_curve({m: lay.run(m) for m in ("baseline", "full")}, root / "figures" / "scale_curve.png")
    doc.p("Last logged med(D*)/med(D) on training batches: "
          + ", ".join(f"{LABELS[m]} {_num(v)}" for m, v in last.items()) + " (1 = metric scale).")
    doc.img(root / "figures" / "scale_curve.png", "med(D*)/med(D) over training (paper Fig. 5)")
    replay = summary.get("replay") or {}
    if replay:
        doc.h(2, "Live replay through the ROS 2 node")
        keys = ("played_images", "received_images", "processed", "recorded", "dropped_queue", "bad_input", "errors",
                "latency_ms_mean", "scale", "common_frames", "max_abs_depth_difference_m")
        cell = {k: _num(v) if isinstance(v, float) else str(v) for k, v in replay.items()}
        doc.table(["counter", "value"], [[k, cell[k]] for k in keys if k in cell])
        doc.p("The recording holds the node's outputs; max_abs_depth_difference_m compares it with offline "
              "inference (objdepth infer) of the same frames: both run the same runtime.Perception code.")
    doc.h(2, "Figures")
    viz = root / "viz" / "full"
    doc.img(viz / "contact_sheet.png", "full model on a held-out drive: image + cuboids (white: ground truth), "
            "depth (near = warm), error vs ground truth (blue too near, red too far), top view")
    for model in ("full", "baseline"):
        plots = lay.eval_json(model, "depth").parent / "plots"
        doc.img(plots / "trajectory_top_view.png", f"camera path, {LABELS[model]} (no scale alignment)")
    doc.img(lay.eval_json("full", "objects").parent / "plots" / "pr_car.png", "Car precision / recall, full model")
    doc.h(2, "Full tables")
    for model, r in depth.items():
        doc.code(f"{LABELS[model]}\n{tables.depth_table(r)}")
    for model, r in odom.items():
        doc.code(f"{LABELS[model]}\n{tables.odometry_table(r)}")
    if objects:
        doc.code(tables.detection_table(objects))
    doc.h(2, "Commands run")
    lane = [st for st in steps if st.background and st.status == "ran"]
    lanes = ("the steps of the ObjectNet lane (" + ", ".join(str(steps.index(st) + 1) for st in lane) + ") ran one "
             "after another in child processes beside the others (the subshell with '&' below; the demo waited for "
             "it before the first step that reads its output, 'wait'), their seconds their own; " if lane else "")
    doc.p("Each step is the objdepth command shown, run in-process in this order; " + lanes + "'reused' steps kept "
          "the outputs of an earlier run (objdepth demo --reuse). Paths are relative to the folder the demo ran in, "
          "shipped configs are named through `objdepth share`, so the commands run as they are from that folder on "
          "any machine with the package installed.")
    doc.table(["#", "step", "status", "seconds", "memory after (MB)"],
              [[str(k), st.name, st.status + (f" ({st.note})" if st.note else ""), _num(st.seconds, 1),
                _num(st.rss_mb, 0)] for k, st in enumerate(steps, 1)])
    cwd, share = Path.cwd(), _share_or_none()
    lines, waiting = [], bool(lane)
    chained = " \\\n  && ".join(portable_command(c, cwd, share) for b in lane for c in b.commands())
    for st in steps:
        if any(st is b for b in lane):
            if st is lane[0]:
                lines.append(f"( {chained} ) &")
            continue
        if waiting and any(p in st.inputs for b in lane for p in b.outputs):
            lines.append("wait  # for the ObjectNet lane")
            waiting = False
        lines += [portable_command(c, cwd, share) for c in st.commands()]
    doc.code("\n".join(lines))
    write_text(root / "report.md", doc.markdown())
    write_text(root / "report.html", doc.html("objdepth demo report"))
    summary = {**summary, "scale_last": last,
               "metrics": {"depth": depth, "odom": odom, "objects": objects}}
    portable = _portable(json.loads(json.dumps(summary, default=_json_default)), cwd, share)
    write_text(root / "demo.json", json.dumps(portable, indent=2) + "\n")
    return root / "report.md"


def _portable(value: Any, cwd: Path, share: Path | None) -> Any:
    """`value` (plain JSON data) with every string passed through `portable_command`: demo.json carries the
    commands, the settings' config and the evaluations' input bags, none of them as a path of this machine."""
    if isinstance(value, str):
        return portable_command(value, cwd, share)
    if isinstance(value, list):
        return [_portable(v, cwd, share) for v in value]
    if isinstance(value, dict):
        return {k: _portable(v, cwd, share) for k, v in value.items()}
    return value


def _json_default(v: Any):
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")
