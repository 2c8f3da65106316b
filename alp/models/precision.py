"""bf16 autocast of the update (``speed.bf16``), on CPUs that compute in bf16 natively.

A CPU does bf16 arithmetic natively with AMX (``amx_bf16``, Intel Sapphire Rapids and later)
or the AVX-512 bf16 dot products (``avx512_bf16``: Intel Cooper Lake, AMD Zen 4). Elsewhere
oneDNN emulates bf16, which is slower than fp32, so the update stays fp32 and says so once.
"""
from __future__ import annotations

import sys
from pathlib import Path

import torch

BF16_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_bf16_flags(cpuinfo: str | None = None) -> list[str]:
    """Which of ``BF16_FLAGS`` the CPU lists (``cpuinfo``: the text of /proc/cpuinfo; read when None)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:  # not Linux: no flags to read
            return []
    flags: set[str] = set()
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            flags.update(line.partition(":")[2].split())
    return [f for f in BF16_FLAGS if f in flags]


def autocast_device(device: torch.device, wanted: bool, cpuinfo: str | None = None) -> str | None:
    """The device type to autocast the update on (``torch.autocast``), or None for fp32.

    ``wanted`` is ``speed.bf16``; without native bf16 (see the module docstring; on CUDA,
    ``torch.cuda.is_bf16_supported``) it prints a one-line note and returns None."""
    if not wanted:
        return None
    if device.type == "cuda":
        if torch.cuda.is_bf16_supported():
            return "cuda"
        print("note: speed.bf16=true, but this GPU has no bf16; the update stays fp32", file=sys.stderr)
        return None
    if cpu_bf16_flags(cpuinfo):
        return "cpu"
    print(f"note: speed.bf16=true, but this CPU has none of {', '.join(BF16_FLAGS)} (/proc/cpuinfo); "
          "the update stays fp32", file=sys.stderr)
    return None
