"""train.precision / eval.precision: fp32, bf16 where the device computes it natively, auto (precision.py)."""

import os
import platform
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from conftest import make_spec
from qdffdt_bench.algo.learner import Learner
from qdffdt_bench.cli import app
from qdffdt_bench.nn.encoders import VectorEncoder
from qdffdt_bench.util import precision
from qdffdt_bench.util.errors import BenchError


@pytest.fixture(params=[True, False], ids=["native", "not-native"])
def native(request, monkeypatch):
    """Run the test as on a CPU with (and one without) native bf16: the hardware probe is the only stand-in."""
    monkeypatch.setattr(precision, "bf16_native", lambda device: request.param)
    return request.param


def test_auto_is_fp32_on_every_cpu_until_bf16_is_shown_harmless(native):
    """One label, one arithmetic: auto does not follow the hardware (issue 43; precision.py) ..."""
    assert precision.resolve("train.precision", "auto", "cpu") == "fp32"
    assert precision.resolve("eval.precision", "auto", "cpu") == "fp32"
    assert precision.resolve("train.precision", "fp32", "cpu") == "fp32"
    assert precision.autocast_dtype("bf16") is torch.bfloat16 and precision.autocast_dtype("fp32") is None


def test_explicit_bf16_without_native_support_fails_in_one_line(native):
    if native:
        assert precision.resolve("eval.precision", "bf16", "cpu") == "bf16"
        return
    with pytest.raises(BenchError) as exc:
        precision.resolve("eval.precision", "bf16", "cpu")
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith('eval.precision = "bf16": cpu has no native bf16')
    assert '"fp32"' in msg


def test_the_learner_uses_the_resolved_precision(fake, native):
    spec = make_spec(fake, sets=['train.precision="auto"', 'eval.precision="auto"'])
    ln = Learner(spec, (5,), 2, False, VectorEncoder)
    assert ln.precision == {"train": "fp32", "eval": "fp32"}  # auto: fp32 everywhere for now
    assert ln.autocast_dtype is None and ln.eval_autocast_dtype is None
    if native:
        ln = Learner(make_spec(fake, sets=['train.precision="bf16"']), (5,), 2, False, VectorEncoder)
        assert ln.precision["train"] == "bf16" and ln.autocast_dtype is torch.bfloat16
    if not native:
        with pytest.raises(BenchError, match='train.precision = "bf16"'):
            Learner(make_spec(fake, sets=['train.precision="bf16"']), (5,), 2, False, VectorEncoder)


def test_the_cli_refuses_bf16_before_touching_a_dataset(tmp_path, monkeypatch):
    """No dataset is collected (nor a run directory made) for a run that cannot go ahead."""
    monkeypatch.setattr(precision, "bf16_native", lambda device: False)
    res = CliRunner().invoke(app, ["run", "--suite", "toy", "--task", "stitch", "--preset", "smoke",
                                   "--set", 'train.precision="bf16"', "--out", str(tmp_path / "runs")])
    assert res.exit_code == 2
    errors = [line for line in res.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and 'train.precision = "bf16"' in errors[0]
    assert "toy.toml (task stitch, preset smoke)" in errors[0]  # the spec file the run resolved
    assert not (tmp_path / "runs").exists() and "collected" not in res.output


@pytest.mark.skipif(platform.system() != "Linux" or platform.machine() != "x86_64", reason="reads /proc/cpuinfo")
def test_a_cpu_without_avx512_or_amx_is_not_native():
    """The probe against the CPU's own flags: oneDNN has bf16 kernels for AVX-512 (BW, VL, DQ), AVX512-BF16
    and AMX on x86, none without any of them."""
    flags = set(next(line for line in Path("/proc/cpuinfo").read_text().splitlines()
                     if line.startswith("flags")).split(":", 1)[1].split())
    cap = os.environ.get("ONEDNN_MAX_CPU_ISA", "ALL").upper()
    if not cap.startswith(("AVX512", "AVX10", "ALL", "DEFAULT")):  # oneDNN capped below AVX-512 (nox -s kernels)
        assert not precision.bf16_native("cpu")
        return
    if not any(f.startswith(("avx512", "amx")) for f in flags):
        assert not precision.bf16_native("cpu")
    if {"avx512bw", "avx512vl", "avx512dq"} <= flags or {"avx512_bf16", "amx_bf16"} & flags:
        assert precision.bf16_native("cpu")



@pytest.mark.skipif(not Path("/proc/cpuinfo").exists(), reason="reads /proc/cpuinfo")
def test_cpu_name_is_the_model_cpuinfo_names():
    """What every benchmark prints beside its numbers: the first 'model name' of /proc/cpuinfo."""
    names = [x.split(":", 1)[1].strip() for x in Path("/proc/cpuinfo").read_text().splitlines()
             if x.startswith("model name")]
    assert precision.cpu_name() == (names[0] if names else platform.processor() or "CPU unknown")


def test_kernels_names_the_level_and_the_caps_in_force(monkeypatch):
    """Provenance's record of the CPU's kernel level: ATen's own capability, oneDNN's bf16 probe, the caps set."""
    monkeypatch.setenv("MKL_ENABLE_INSTRUCTIONS", "AVX")
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA", raising=False)
    k = precision.kernels()
    assert k["aten"] == torch.backends.cpu.get_cpu_capability() and k["bf16_native"] == precision.bf16_native("cpu")
    assert k["caps"]["MKL_ENABLE_INSTRUCTIONS"] == "AVX" and "ONEDNN_MAX_CPU_ISA" not in k["caps"]
