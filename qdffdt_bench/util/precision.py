"""Which arithmetic a run uses: ``train.precision`` / ``eval.precision`` = fp32, bf16 or auto.

bf16 autocast pays only where the hardware computes bf16 natively. On an x86 CPU that is AVX-512 or AMX
(oneDNN's bf16 kernels); elsewhere PyTorch falls back to a reference loop: measured on an AVX2-only AMD
EPYC (torch 2.13, 2 threads), a 2048² matmul runs at 0.3 GFLOP/s in bf16 against 170 in fp32 — a run would
take hundreds of times longer. So an explicit ``bf16`` there is refused in one line.

``auto`` means fp32 on every machine. Picking bf16 where it is native would make one command train in bf16
on an AVX-512-bf16 EPYC or an AMX Xeon and in fp32 on an AVX2 EPYC, under one label and spec hash, while
bf16's effect on what a run *learns* is unmeasured (the study that would settle it: hopper- and
walker2d-medium-replay, fp32 against bf16, 5 seeds, on a bf16-native machine). So a label means one
arithmetic everywhere, and bf16 is one explicit ``--set train.precision="bf16"`` away where it is native.
Every run records the resolved precision beside the CPU's kernel level (:func:`kernels`) in its provenance.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from .errors import BenchError

if TYPE_CHECKING:
    from ..specs.schema import TaskSpec


def cpu_name() -> str:
    """This machine's CPU model as /proc/cpuinfo names it (every benchmark prints it beside its numbers: the
    CPU differs between sessions), or "CPU unknown" where that file is absent."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "CPU unknown"


def bf16_native(device: str | torch.device) -> bool:
    """Whether ``device`` computes bf16 matmuls natively: a CUDA GPU that supports bf16, a CPU for which oneDNN
    has bf16 kernels (AVX-512 or AMX on x86, bf16 extensions on Arm); other device types are trusted."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        try:
            return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        except (AttributeError, RuntimeError):  # a build without oneDNN: no fast bf16 path
            return False
    return True


# Where ``auto`` may pick bf16: nowhere until a learning study shows bf16 harmless (module docstring).
AUTO_BF16 = False

# The kernel caps torch's CPU libraries read from the environment (ATen's vectorised ops, oneDNN, MKL):
# a capped run rounds as a lower CPU does (`nox -s kernels`), so provenance records them.
KERNEL_CAPS = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS")


def kernels() -> dict[str, object]:
    """The CPU's kernel level as this process uses it: ATen's capability (DEFAULT, AVX2, AVX512, ...), whether
    oneDNN has bf16 kernels, the CPU's model and any cap set in the environment (provenance, beside the
    precision: the same spec rounds differently at another level)."""
    return {"cpu": cpu_name(), "aten": torch.backends.cpu.get_cpu_capability(), "bf16_native": bf16_native("cpu"),
            "caps": {k: os.environ[k] for k in KERNEL_CAPS if k in os.environ}}


def resolve(field: str, value: str, device: str | torch.device) -> str:
    """The precision a run uses for ``field`` (e.g. ``"train.precision"``): ``value`` itself; ``auto`` → fp32
    (bf16 only where :data:`AUTO_BF16` and :func:`bf16_native` hold). Explicit bf16 where it is not native
    raises a one-line error."""
    if value == "fp32":
        return "fp32"
    native = bf16_native(device)
    if value == "auto":
        return "bf16" if AUTO_BF16 and native else "fp32"
    if value == "bf16" and not native:
        raise BenchError(
            f'{field} = "bf16": {torch.device(device)} has no native bf16 arithmetic (oneDNN has no bf16 kernels '
            f'for this CPU: no AVX-512 or AMX), where bf16 runs hundreds of times slower than fp32; set {field} '
            'to "fp32" (or "auto")')
    return value


def of_spec(spec: TaskSpec, device: str | torch.device) -> dict[str, str]:
    """``{"train": …, "eval": …}``: the spec's training and inference precision as resolved on ``device``."""
    return {"train": resolve("train.precision", spec.train.precision, device),
            "eval": resolve("eval.precision", spec.eval.precision, device)}


def autocast_dtype(precision: str) -> torch.dtype | None:
    """The autocast dtype of a resolved precision (None: plain fp32)."""
    return torch.bfloat16 if precision == "bf16" else None
