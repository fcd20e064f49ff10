"""`precision: auto`: bf16 only where the hardware computes it natively and a probe finds it faster.

Each branch is forced (CPU flags, probe times), so the test passes on any CPU; a bf16-emulating CPU
(AVX2 only) must never get bf16, whatever a probe would say.
"""

from __future__ import annotations

import pytest
import torch

from objdepth_ros.model import precision
from objdepth_ros.model.config import ModelConfig


@pytest.fixture(autouse=True)
def _fresh_cache():
    precision._resolve_auto.cache_clear()
    yield
    precision._resolve_auto.cache_clear()


def _probe(times: dict[str, float]):
    return lambda p, device, repeats=3: times[p]


def test_explicit_precisions_pass_through_and_bad_names_fail():
    assert precision.resolve_precision("fp32").precision == "fp32"
    assert precision.resolve_precision("bf16").precision == "bf16"
    with pytest.raises(ValueError, match="precision must be one of"):
        precision.resolve_precision("fp8")


def test_fp16_is_an_inference_precision_only():
    assert precision.resolve_precision("fp16", "cuda").precision == "fp16"  # as given: never probed, never auto
    conv = torch.nn.Conv2d(3, 4, 3)
    with precision.inference("fp16"):
        assert conv(torch.rand(1, 3, 8, 8)).dtype == torch.float16
    with pytest.raises(ValueError, match="precision must be one of"):
        ModelConfig(precision="fp16").validate()  # a checkpoint's (training) precision: fp32 or bf16


def test_auto_without_native_bf16_is_fp32_and_never_probes(monkeypatch):
    monkeypatch.setattr(precision, "cpu_flags", lambda: {"avx2", "fma", "avx512f"})
    monkeypatch.setattr(precision, "_probe_ms", lambda *a, **k: pytest.fail("no probe without native bf16"))
    choice = precision.resolve_precision("auto", "cpu")
    assert choice.precision == "fp32" and "no native bf16" in choice.reason


@pytest.mark.parametrize("flag", ["avx512_bf16", "amx_bf16"])
def test_auto_with_native_bf16_takes_bf16_when_the_probe_is_faster(monkeypatch, flag):
    monkeypatch.setattr(precision, "cpu_flags", lambda: {"avx2", flag})
    monkeypatch.setattr(precision, "_probe_ms", _probe({"fp32": 10.0, "bf16": 5.0}))
    choice = precision.resolve_precision("auto", "cpu")
    assert choice.precision == "bf16" and flag in choice.reason and "5.0 ms vs fp32 10.0 ms" in choice.reason


def test_auto_with_native_bf16_keeps_fp32_when_the_probe_is_not_faster(monkeypatch):
    monkeypatch.setattr(precision, "cpu_flags", lambda: {"avx512_bf16"})
    monkeypatch.setattr(precision, "_probe_ms", _probe({"fp32": 10.0, "bf16": 9.5}))
    choice = precision.resolve_precision("auto", "cpu")
    assert choice.precision == "fp32" and "not faster" in choice.reason


def test_cpu_flags_reads_proc_cpuinfo_format(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse avx2 avx512_bf16\n\nprocessor\t: 1\n")
    assert precision.cpu_flags(info) == {"fpu", "sse", "avx2", "avx512_bf16"}
    assert precision.cpu_flags(tmp_path / "missing") == set()


def test_the_probe_runs_both_precisions_on_this_machine():
    for p in ("fp32", "bf16"):
        assert precision._probe_ms(p, torch.device("cpu"), repeats=1) > 0
