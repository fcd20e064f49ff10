"""Why OpenVINO beside torch training segfaulted: a stale alternate signal stack, reproduced in isolation.

Each `openvino.Core` loads its own CPU plugin. The plugin's constructor (OpenVINO's SigAltStackSetup, there so
that signal frames have room for AMX state) mmaps a new alternate signal stack for the calling thread and
remembers the one it replaced; its destructor unmaps its stack and, where its stack is still the thread's,
puts the remembered one back. Plugins released oldest first therefore leave the thread's alternate stack on
memory that an earlier plugin has already unmapped. Nothing fails then; the next signal whose handler runs on
the alternate stack (CPython installs its handlers with SA_ONSTACK: SIGINT from Ctrl-C, the trainer's own
stop, SIGTERM) writes its frame into whatever now lives there, and dies with SIGSEGV (silently: faulthandler's
handler needs the same stack). In the test suite that was test_train_modes' Ctrl-C test, long after the
OpenVINO test had finished, with the alternate stack lying over a shared library mapped there since.

Each scenario runs in a child process (it may die) and reports the thread's alternate stack after the
engines are released (mapped or not) and whether a Python SIGINT handler then ran:

- `cores-oldest-first`: three Cores, one network each (the old OnnxEngine), released oldest first: SIGSEGV;
- `cores-newest-first`: the same released newest first (each restore finds a live stack): survives;
- `one-core`: one Core for the three networks, released oldest first: survives (what runtime.backends does);
- `engines-with-training`: the project's OnnxEngine (openvino) made twice and the first released before the
  second (a weight swap), torch training steps in between, then SIGINT: survives with the fix.

No torch thread pool, OpenMP runtime (torch's libgomp, OpenVINO's TBB), allocator or import order is needed:
the first three scenarios never import torch. Run from the repository root:

    PYTHONPATH=. .venv/bin/python bench/openvino_sigaltstack.py [--json OUT]
"""

from __future__ import annotations

import argparse
import ctypes
import json
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

from scratch import scratch_folder

SCENARIOS = ("cores-oldest-first", "cores-newest-first", "one-core", "engines-with-training")


class _Stack(ctypes.Structure):
    _fields_ = [("ss_sp", ctypes.c_void_p), ("ss_flags", ctypes.c_int), ("ss_size", ctypes.c_size_t)]


def alternate_stack() -> dict[str, Any]:
    """This thread's alternate signal stack: address, size, and the permissions of the mapping its top lies in
    (None: unmapped, i.e. a stale stack; the kernel writes a signal frame from the top down)."""
    libc = ctypes.CDLL(None, use_errno=True)
    ss = _Stack()
    if libc.sigaltstack(None, ctypes.byref(ss)) != 0:
        raise OSError(ctypes.get_errno(), "sigaltstack")
    sp, size = ss.ss_sp or 0, int(ss.ss_size)
    disabled = bool(ss.ss_flags & 2)  # SS_DISABLE
    top = sp + size - 1
    perms = None
    if not disabled:
        for line in Path("/proc/self/maps").read_text().splitlines():
            lo, hi = (int(v, 16) for v in line.split()[0].split("-"))
            if lo <= top < hi:
                perms = line.split()[1]
                break
    return {"sp": hex(sp), "size": size, "disabled": disabled, "top_mapping": perms}


def _compile(core: Any, onnx: str) -> tuple[Any, Any]:
    import numpy as np

    model = core.compile_model(onnx, "CPU", {"INFERENCE_NUM_THREADS": 1})
    request = model.create_infer_request()
    request.infer([np.zeros(tuple(model.inputs[0].shape), np.float32)])
    return model, request


def _train_steps(steps: int = 3) -> None:
    import torch

    net = torch.nn.Sequential(torch.nn.Conv2d(3, 8, 3), torch.nn.ReLU(), torch.nn.Conv2d(8, 1, 3))
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    for _ in range(steps):
        opt.zero_grad()
        net(torch.rand(1, 3, 32, 32)).mean().backward()
        opt.step()


def child(scenario: str, folder: Path) -> dict[str, bool]:
    """Run one scenario in this process: prints the alternate stack after the release, then whether the SIGINT
    handler ran (if the process survives the signal)."""
    import gc

    onnx = str(folder / "depth.onnx")
    before = alternate_stack()
    if scenario in ("cores-oldest-first", "cores-newest-first", "one-core"):
        import openvino as ov

        shared = ov.Core() if scenario == "one-core" else None
        held = [(core, *_compile(core, onnx)) for core in (shared or ov.Core() for _ in range(3))]
        order = range(3) if scenario != "cores-newest-first" else range(2, -1, -1)
        for i in order:
            held[i] = None
            gc.collect()
    else:
        from objdepth_ros.runtime.backends import OnnxEngine
        from objdepth_ros.runtime.onnx_export import read_manifest

        manifest = read_manifest(folder)
        first = OnnxEngine("openvino", folder, manifest, threads=1)
        _train_steps()
        second = OnnxEngine("openvino", folder, manifest, threads=1)  # a weight swap: the new engine first
        del first
        gc.collect()
        _train_steps()
        del second
        gc.collect()
    print(json.dumps({"before": before, "after": alternate_stack()}), flush=True)  # before it may die
    ran: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: ran.append(signum))
    signal.raise_signal(signal.SIGINT)
    return {"handler_ran": bool(ran)}


def export(folder: Path) -> None:
    """The lite networks at 160x64 (random weights), DepthNet and PoseNet only."""
    import dataclasses

    import torch

    from objdepth_ros.model.config import ModelConfig
    from objdepth_ros.model.networks import build_models
    from objdepth_ros.runtime.onnx_export import export_onnx

    torch.manual_seed(0)
    cfg = dataclasses.replace(ModelConfig.from_yaml("config/model_lite.yaml"), input_size=(160, 64)).validate()
    export_onnx(build_models(cfg).eval(), folder, objects=False)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--child", choices=SCENARIOS, help=argparse.SUPPRESS)
    ap.add_argument("--folder", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args.folder)), flush=True)
        return 0
    folder = scratch_folder("objdepth_sigaltstack_")
    export(folder)
    results = {}
    for scenario in SCENARIOS:
        proc = subprocess.run([sys.executable, __file__, "--child", scenario, "--folder", str(folder)],
                              capture_output=True, text=True, timeout=300)
        seen: dict[str, Any] = {}
        for line in proc.stdout.strip().splitlines():
            if line.startswith("{"):
                seen.update(json.loads(line))
        died = f"signal {signal.Signals(-proc.returncode).name}" if proc.returncode < 0 else None
        results[scenario] = {"returncode": proc.returncode, "died_of": died, **seen,
                             "stderr": proc.stderr[-400:] if proc.returncode else ""}
        after = seen.get("after", {})
        print(f"{scenario:24s} exit {proc.returncode:4d} {died or 'survived SIGINT':16s} "
              f"alt stack after release: {after.get('sp', '?')} mapped {after.get('top_mapping', '?')}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    expected = {"cores-oldest-first": False, "cores-newest-first": True, "one-core": True,
                "engines-with-training": True}
    return 0 if all((results[s]["returncode"] == 0) == ok for s, ok in expected.items()) else 1


if __name__ == "__main__":
    sys.exit(main())
