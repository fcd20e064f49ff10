"""objdepth demo --quick end to end: every step runs, the report holds the evaluation's numbers, the live node
records what offline inference computes, and --reuse keeps finished steps."""

from __future__ import annotations

import json
import os
import re
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from objdepth_ros.cli import main
from objdepth_ros.demo.pipeline import QUICK, DemoError, DemoSettings, Lane, Layout, Step, lane_threads, plan
from objdepth_ros.demo.report import portable_command, write_report
from objdepth_ros.resources import share_dir
from objdepth_ros.runtime.backends import resident_mb


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "run"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    return out


def _md_row(report: str, first: str, second: str) -> list[str]:
    for line in report.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) > 2 and cells[0] == first and cells[1] == second:
            return cells
    raise AssertionError(f"no table row '{first} | {second}' in the report")


def test_quick_demo_writes_the_report_with_the_evaluation_numbers(demo):
    report_dir = demo / "report"
    for name in ("report.md", "report.html", "demo.json", "figures/scale_curve.png", "viz/full/contact_sheet.png",
                 "eval/full/depth.json", "eval/full/odom.json", "eval/full/objects.json", "eval/baseline/depth.json",
                 "eval/baseline/odom.json", "eval/full/plots/trajectory_top_view.png"):
        assert (report_dir / name).is_file(), name
    report = (report_dir / "report.md").read_text()
    for model, label in (("baseline", "baseline (Monodepth2)"), ("full", "full (objects + scale loss + joint)")):
        depth = json.loads((report_dir / "eval" / model / "depth.json").read_text())
        row = _md_row(report, label, "none (metric)")
        assert row[2:9] == [f"{depth['unscaled'][k]:.3f}" for k in ("abs_rel", "sq_rel", "rmse", "rmse_log",
                                                                      "a1", "a2", "a3")]
        scaled = _md_row(report, label, "per-image median")
        assert scaled[2] == f"{depth['median_scaled']['abs_rel']:.3f}"
        assert depth["frames"] == len(QUICK.test_seeds) * QUICK.test_frames  # both held-out drives, own stamps
        odom = json.loads((report_dir / "eval" / model / "odom.json").read_text())
        assert f"| {label} | {odom['snippet_ate']['mean']:.4f} ± " in report
        # the first paragraph after the run summary says whether each model collapsed, from the spread
        verdict = "COLLAPSED to a nearly constant depth" if depth["spread"]["constant"] else "not collapsed"
        first_lines = report.split("## Depth on the held-out drives")[0]
        assert f"{label}: {verdict} (std of log depth per image {depth['spread']['pred_log_std']:.2f}" in first_lines
    assert "| Car | 3d | 0.7 |" in report and "| Car | bev | 0.5 |" in report
    assert "Pedestrian" not in report.split("## 3D objects")[1].split("##")[0]
    # ObjectNet pretrained in its own process beside the baseline; its progress went to a log of its own
    summary = json.loads((report_dir / "demo.json").read_text())
    objnet = next(st for st in summary["steps"] if st["name"].startswith("ObjectNet pretraining"))
    assert objnet["status"] == "ran" and "own process" in objnet["note"] and objnet["seconds"] > 0
    assert "--threads 1" in objnet["commands"][0] and [*demo.glob("logs/*train-objects.log")]
    html = (report_dir / "report.html").read_text()
    separators = sum(line.startswith("| --- |") for line in report.splitlines())
    assert html.count("<table>") == separators >= 6 and "scale_curve.png" in html
    for command in ("objdepth synth", "objdepth train-objects", "objdepth train --config", "--mode full", "--init",
                    "--mode baseline", "objdepth infer", "objdepth eval depth", "objdepth eval odom",
                    "objdepth eval objects", "objdepth viz", "objdepth_node --ros-args", "objdepth play",
                    "-p input_reliability:=reliable"):
        assert command in report, command
    _assert_no_machine_path(report_dir, [demo, share_dir()])
    video = cv2.VideoCapture(str(report_dir / "viz" / "full" / "video.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == len(range(0, QUICK.test_frames, QUICK.viz_every))


def test_live_replay_records_every_frame_as_offline_inference_computes_it(demo):
    summary = json.loads((demo / "report" / "demo.json").read_text())
    replay = summary["replay"]
    assert replay["played_images"] == replay["recorded"] == replay["common_frames"] == QUICK.test_frames
    assert replay["max_abs_depth_difference_m"] == 0.0
    assert all(step["status"] == "ran" for step in summary["steps"])
    if sys.platform == "linux":  # each step records the process's memory after it
        assert all(step["rss_mb"] > 50 for step in summary["steps"])


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")
def test_resident_memory_grows_with_a_touched_allocation():
    before = resident_mb()
    block = np.ones(200 * 2**20, np.uint8)  # 200 MB, every page written
    grown = resident_mb() - before
    del block
    assert 180 < grown < 260


def test_reuse_keeps_finished_steps_and_a_second_plain_run_is_refused(demo, capsys):
    assert main(["demo", "--quick", "--out", str(demo)]) == 1
    assert "--reuse" in capsys.readouterr().err
    assert main(["demo", "--quick", "--reuse", "--out", str(demo)]) == 0
    steps = json.loads((demo / "report" / "demo.json").read_text())["steps"]
    status = {s["name"]: s["status"] for s in steps}
    for name, st in status.items():
        expected = "ran" if name.startswith(("evaluation", "live replay", "visualization")) else "reused"
        assert st == expected, (name, st)


def test_compare_recordings_pairs_by_stamp_and_reports_the_largest_depth_difference(tmp_path):
    import numpy as np

    from objdepth_ros.bag.writer import BagWriter
    from objdepth_ros.demo.replay import compare_recordings
    from objdepth_ros.records import Prediction

    K = np.array([[50.0, 0, 16], [0, 50.0, 8], [0, 0, 1]])

    def bag(path, depths: dict[int, float]):
        with BagWriter(path) as w:
            for stamp, d in depths.items():
                w.write_prediction(Prediction(stamp, "camera", np.full((16, 32), d, np.float32), K, [], np.eye(4)))
        return path

    offline = bag(tmp_path / "offline", {10: 5.0, 20: 6.0, 30: 7.0})
    live = bag(tmp_path / "live", {20: 6.25, 30: 7.0, 40: 1.0})  # 40 was never inferred offline
    got = compare_recordings(live, offline)
    assert got == {"live_frames": 3, "offline_frames": 3, "common_frames": 2, "max_abs_depth_difference_m": 0.25}


def test_objectnet_alone_pretrains_on_the_extra_drives_and_test_seeds_stay_held_out(tmp_path):
    lay = Layout(tmp_path, QUICK)
    steps = {st.name: st.argv for st in plan(lay, QUICK, domain_id=0)}
    extra = str(lay.objects_only[0])
    objnet = next(argv for name, argv in steps.items() if name.startswith("ObjectNet pretraining"))
    assert extra in objnet
    assert f"synthetic ObjectNet-only drive, seed {QUICK.object_seeds[0]}" in steps
    depth = [argv for name, argv in steps.items() if name.startswith(("depth + pose", "mode full"))]
    assert len(depth) == 2 and all(extra not in argv and str(lay.train[0]) in argv for argv in depth)
    # ObjectNet's short pretraining at its own learning rate; the depth stages keep the config's
    assert objnet[objnet.index("--lr") + 1] == f"{QUICK.objects_lr:g}" and DemoSettings().objects_lr == 0.006
    assert all("--lr" not in argv for argv in depth)
    # and on crops (the quick mode's 64 of 128 px: the path runs in the suite's demo)
    assert objnet[objnet.index("--crop-width") + 1] == str(QUICK.objects_crop_width) == "64"
    assert all("--crop-width" not in argv for argv in depth)
    default = plan(Layout(tmp_path / "default", DemoSettings()), DemoSettings(), domain_id=0)
    assert DemoSettings().objects_crop_width == 0 and all("--crop-width" not in st.argv for st in default)
    with pytest.raises(ValueError, match=r"test seeds \[15\] are also training seeds"):
        DemoSettings(test_seeds=(15, 101))


def test_objectnet_pretrains_in_a_child_process_beside_the_baseline_on_half_the_threads(tmp_path):
    def training(settings: DemoSettings) -> dict[str, Step]:
        return {st.argv[0] + ("" if st.argv[0] != "train" else " " + st.argv[st.argv.index("--mode") + 1]): st
                for st in plan(Layout(tmp_path, settings), settings, domain_id=0) if st.argv[:1] in (["train"],
                                                                                            ["train-objects"])}

    def threads(step: Step) -> int | None:
        return int(step.argv[step.argv.index("--threads") + 1]) if "--threads" in step.argv else None

    lanes = training(replace(QUICK, threads=5))
    assert lanes["train-objects"].background and not lanes["train baseline"].background
    # the lane renders ObjectNet's own drives first, on its own share; the demo renders the test drives on the other
    synth = {st.name: st for st in plan(Layout(tmp_path, replace(QUICK, threads=5)), replace(QUICK, threads=5), 0)
             if st.argv[:1] == ["synth"]}
    workers = {name: (st.background, st.argv[st.argv.index("--workers") + 1] if "--workers" in st.argv else None)
               for name, st in synth.items()}
    assert workers == {f"synthetic train drive, seed {QUICK.train_seeds[0]}": (False, None),
                       f"synthetic ObjectNet-only drive, seed {QUICK.object_seeds[0]}": (True, "2"),
                       **{f"synthetic test drive, seed {k}": (False, "3") for k in QUICK.test_seeds}}
    assert [threads(lanes[k]) for k in ("train-objects", "train baseline", "train full")] == [2, 3, 5]
    assert lane_threads(replace(QUICK, threads=5)) == (2, 3, 5)
    # one thread, a GPU, or --sequential: one step after the other, each on every thread
    for settings in (replace(QUICK, threads=1), replace(QUICK, threads=4, device="cuda"),
                     replace(QUICK, threads=4, lanes=False)):
        assert lane_threads(settings) is None
        one = training(settings)
        assert not any(st.background for st in one.values())
        assert {threads(st) for st in one.values()} == {settings.threads}
    assert {threads(st) for st in training(replace(QUICK, threads=0, lanes=False)).values()} == {None}


def test_a_failing_lane_step_names_itself_its_command_and_its_log_and_the_lane_runs_nothing_after_it(tmp_path):
    lane = Lane()
    step = Step("ObjectNet pretraining", ["train-objects", "--config", str(tmp_path / "missing.yaml"), "--data",
                                          str(tmp_path), "--out", str(tmp_path / "objnet")], [tmp_path / "x"])
    after = Step("a later step", ["synth", "--out", str(tmp_path / "drive"), "--frames", "2"], [tmp_path / "drive"])
    lane.add(step, tmp_path / "logs" / "objnet.log")
    lane.add(after, tmp_path / "logs" / "after.log")
    with pytest.raises(DemoError, match=r"(?s)step 'ObjectNet pretraining' failed with status [1-9].*"
                                        r"objdepth train-objects --config .*its whole log: .*objnet.log"):
        lane.wait(step)
    with pytest.raises(DemoError, match="'a later step' did not run: a step before it in its lane failed"):
        lane.wait(after)
    lane.close()
    assert step.seconds > 0 and (tmp_path / "logs" / "objnet.log").stat().st_size > 0
    assert not (tmp_path / "drive").exists() and not (tmp_path / "logs" / "after.log").exists()


def test_stopping_a_lane_ends_its_running_child_and_runs_nothing_after_it(tmp_path):
    lane = Lane()
    long = Step("a long drive", ["synth", "--out", str(tmp_path / "long"), "--frames", "100000", "--size", "64x32"],
                [tmp_path / "long"])
    after = Step("after it", ["synth", "--out", str(tmp_path / "after"), "--frames", "2"], [tmp_path / "after"])
    lane.add(long, tmp_path / "long.log")
    lane.add(after, tmp_path / "after.log")
    time.sleep(2.0)  # the child is rendering
    t0 = time.perf_counter()
    lane.stop()
    assert time.perf_counter() - t0 < 60
    with pytest.raises(KeyboardInterrupt):  # stopped as by Ctrl-C: --reuse picks it up
        lane.wait(long)
    with pytest.raises(DemoError, match="did not run"):
        lane.wait(after)
    assert not (tmp_path / "after").exists()


def _assert_no_machine_path(report_dir: Path, roots: list[Path]) -> None:
    """report.md, report.html and demo.json hold no absolute path: none under `roots`, none whose first folder
    exists here (ROS topic names such as /camera/image_raw have none). Relative paths may climb out of the
    folder the demo ran in (../../tmp/...): they hold a root's text but are not absolute."""
    for name in ("report.md", "report.html", "demo.json"):
        text = (report_dir / name).read_text()
        for token in re.findall(r"(?<![^\s='\"(\[])/[^\s'\"<>)`,\]]+", text):
            parts = Path(token).parts
            assert not any(token.startswith(str(root)) for root in roots), (name, token)
            assert len(parts) < 2 or not Path(parts[0], parts[1]).exists(), (name, token)


def test_portable_command_names_shipped_configs_by_share_and_the_rest_relative_to_the_run_folder(tmp_path):
    share, cwd = tmp_path / "venv" / "share" / "objdepth_ros", tmp_path / "work"
    command = (f"objdepth train --config {share}/config/train_synth_cpu.yaml --data {cwd}/runs/d/data/a "
               f"--out {tmp_path}/elsewhere/full -p checkpoint:={cwd}/runs/d/last.pt '{cwd}/with space/x' "
               "-r image:=/camera/image_raw --topics /camera/camera_info")
    got = portable_command(command, cwd, share)
    assert got == ("objdepth train --config $(objdepth share config/train_synth_cpu.yaml) --data runs/d/data/a "
                   "--out ../elsewhere/full -p checkpoint:=runs/d/last.pt 'with space/x' "
                   "-r image:=/camera/image_raw --topics /camera/camera_info")
    assert portable_command(command, cwd, None).startswith("objdepth train --config ../venv/share/objdepth_ros/")


def test_the_report_commands_carry_no_absolute_machine_path(tmp_path, monkeypatch):
    """A demo run into an absolute --out from another folder: every command of report.md, report.html and
    demo.json is relative to that folder or names the shipped config through `objdepth share`."""
    ran_in = tmp_path / "here"
    ran_in.mkdir()
    monkeypatch.chdir(ran_in)
    s = DemoSettings()
    lay = Layout(tmp_path / "runs" / "demo", s)  # absolute, as `objdepth demo --out /abs/path` gives it
    steps = plan(lay, s, domain_id=7)
    summary = {"quick": False, "reuse": False, "settings": {"train_config": s.train_config}, "wall_s": 60.0,
               "cpu_count": os.cpu_count(), "load_average": {"min": 0.5, "max": 1.5}, "replay": {},
               "steps": [{"name": st.name, "commands": st.commands(), "status": "ran"} for st in steps]}
    assert any(str(share_dir()) in c for st in steps for c in st.commands())  # what the demo used to print
    report = write_report(lay, s, steps, summary).read_text()
    _assert_no_machine_path(lay.report, [tmp_path, share_dir()])
    assert ("objdepth train-objects --config $(objdepth share config/train_synth_cpu.yaml) "
            "--data ../runs/demo/data/train_s11_640x192_f100") in report
    assert "--params-file $(objdepth share config/objdepth_node.yaml) -p checkpoint:=../runs/demo/full/" in report
    summary = json.loads((lay.report / "demo.json").read_text())
    assert summary["settings"]["train_config"] == "$(objdepth share config/train_synth_cpu.yaml)"
