"""`--precision auto`: bf16 autocast only where the hardware computes bf16 natively, fp32 elsewhere.

bf16 pays only with native bf16 arithmetic: AMX (amx_bf16) or AVX512-BF16 (avx512_bf16) on a CPU, or
a CUDA device. Elsewhere the bf16 matmuls are emulated and measured 2.5x slower than fp32 on an Ice Lake
Xeon (issue 26), so `auto` gives fp32 there, and an explicit bf16 warns once. `auto` is resolved to
fp32 or bf16 where the command line meets the trainer (`tirl train`), so a run's config.json and its
hash hold the precision that actually ran, and a config that says nothing about precision stays the
fp32 default it always was (its job hash unchanged, run.LATER_FEATURES).
"""

from __future__ import annotations

import sys
from pathlib import Path

from tirl.errors import UsageError

CHOICES = ("auto", "fp32", "bf16")
NATIVE_CPU_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> set[str]:
    """The CPU feature flags the kernel reports (empty where /proc/cpuinfo does not exist)."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return set()
    return next((set(line.split(":", 1)[1].split()) for line in text.splitlines() if line.startswith("flags")),
                set())


def native_bf16(device: str, flags: set[str]) -> bool:
    """Whether bf16 matmuls run natively on device: a CUDA device, or a CPU with AMX or AVX512-BF16."""
    return device.startswith("cuda") or any(f in flags for f in NATIVE_CPU_FLAGS)


def resolve_precision(requested: str, device: str = "cpu", flags: set[str] | None = None) -> str:
    """fp32 or bf16 for --precision requested: auto picks bf16 only where native_bf16; an explicit bf16
    without it prints one warning line to stderr (and is kept)."""
    if requested not in CHOICES:
        raise UsageError(f"unknown --precision {requested!r}; valid: {', '.join(CHOICES)}")
    native = native_bf16(device, cpu_flags() if flags is None else flags)
    if requested == "auto":
        return "bf16" if native else "fp32"
    if requested == "bf16" and not native:
        print("tirl: warning: --precision bf16 on a CPU without native bf16 (no AMX or AVX512-BF16): "
              "emulated, usually slower than fp32; --precision auto picks fp32 here", file=sys.stderr)
    return requested
