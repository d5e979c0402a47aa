"""Where a figure was measured: the CPU model and the instruction-set path its kernels take.

No torch import here (the client role stays light): the ISA path comes from ``/proc/cpuinfo``'s
flags, and torch's own dispatch level (``torch.backends.cpu.get_cpu_capability()``, which
``ATEN_CPU_CAPABILITY`` can lower) is added only where torch is already loaded.
"""
from __future__ import annotations

import os
import platform
import sys
from functools import lru_cache
from typing import Dict, Iterable, Optional

# the paths that decide how the planner's matrix products run, fastest first
ISA_PATHS = ("AMX", "AVX-512 (BF16)", "AVX-512", "AVX2", "other")


def isa_path(flags: Iterable[str]) -> str:
    """The best of ``ISA_PATHS`` that a set of /proc/cpuinfo flags offers: ``AMX`` (tiles with
    bfloat16: native bfloat16 products), ``AVX-512 (BF16)``, ``AVX-512``, ``AVX2``, else ``other``."""
    f = set(flags)
    if {"amx_tile", "amx_bf16"} <= f:
        return "AMX"
    if "avx512f" in f and "avx512_bf16" in f:
        return "AVX-512 (BF16)"
    if "avx512f" in f:
        return "AVX-512"
    if "avx2" in f:
        return "AVX2"
    return "other"


def _cpuinfo(text: str) -> Dict[str, str]:
    """The first processor's ``model name`` and ``flags`` from /proc/cpuinfo text."""
    out: Dict[str, str] = {}
    for line in text.splitlines():
        key, _, val = line.partition(":")
        key = key.strip()
        if key in ("model name", "flags", "Features") and key not in out:
            out[key] = val.strip()
        if not line.strip() and out:
            break
    return out


@lru_cache(maxsize=1)
def _cpu() -> tuple:
    try:
        with open("/proc/cpuinfo") as f:
            info = _cpuinfo(f.read())
    except OSError:
        info = {}
    model = info.get("model name") or platform.processor() or platform.machine() or "unknown"
    flags = (info.get("flags") or info.get("Features") or "").split()
    return model, isa_path(flags) if flags else "unknown", "amx_bf16" in flags or "avx512_bf16" in flags


def host_info(dtype: Optional[str] = None) -> dict:
    """``cpu`` (model name), ``isa`` (one of ``ISA_PATHS``, or ``unknown`` without /proc/cpuinfo),
    ``native_bfloat16`` (the CPU multiplies bfloat16 in hardware), ``torch_kernels`` (torch's
    dispatch level, when torch is loaded), ``threads`` (torch's, when loaded), the ``ATEN_CPU_CAPABILITY``
    / ``ONEDNN_MAX_CPU_ISA`` overrides when set, and ``dtype`` when given (the sampler's precision)."""
    model, isa, bf16 = _cpu()
    out = {"cpu": model, "isa": isa, "native_bfloat16": bool(bf16), "cores": os.cpu_count()}
    torch = sys.modules.get("torch")
    if torch is not None:
        try:
            out["torch_kernels"] = str(torch.backends.cpu.get_cpu_capability())
            out["threads"] = int(torch.get_num_threads())
        except (AttributeError, RuntimeError):
            pass
    for var in ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA"):
        if os.environ.get(var):
            out[var] = os.environ[var]
    if dtype is not None:
        out["dtype"] = str(dtype)
    return out


def describe(info: dict) -> str:
    """One line for a table's footer: ``CPU AMD EPYC, AVX2 path (torch kernels AVX2), float32``."""
    parts = [f"CPU {info.get('cpu', 'unknown')}", f"{info.get('isa', 'unknown')} path"]
    if info.get("torch_kernels"):
        parts[-1] += f" (torch kernels {info['torch_kernels']})"
    extra = [f"{v}={info[v]}" for v in ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA") if info.get(v)]
    if info.get("dtype"):
        native = info.get("native_bfloat16")
        d = str(info["dtype"])
        if d == "bfloat16" and native is False:
            d += " (emulated: no native bfloat16)"
        parts.append(f"sampling in {d}")
    return ", ".join(parts + extra)
