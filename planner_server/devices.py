"""Where torch work runs: ``cpu`` (the default and the tested path), ``cuda`` or ``auto``."""
from __future__ import annotations


class DeviceError(ValueError):
    pass


def resolve_device(name: str) -> str:
    """``cpu`` | ``cuda`` | ``cuda:N`` | ``auto`` (CUDA when torch sees one) -> a torch device string."""
    if name == "cpu":
        return "cpu"
    if name != "auto" and not name.startswith("cuda"):
        raise DeviceError(f"unknown device {name!r}: cpu, cuda or auto")
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if not torch.cuda.is_available():
        raise DeviceError(f"device {name!r} asked for, but torch sees no CUDA device here (use auto or cpu)")
    return name


def fast_bfloat16(device: str) -> bool:
    """Whether bfloat16 matrix products run fast on ``device``: any CUDA device, or a CPU with AMX
    tiles or AVX512-BF16 (elsewhere torch emulates them, slower than float32)."""
    import torch

    if str(device).startswith("cuda"):
        return True
    cpu = getattr(torch, "cpu", None)
    probes = [getattr(cpu, n, None) for n in ("_is_amx_tile_supported", "_is_avx512_bf16_supported")]
    return any(bool(f()) for f in probes if callable(f))


def resolve_dtype(name: str, device: str):
    """The sampling network's precision: ``float32`` | ``bfloat16`` | ``auto`` | ``int8`` |
    ``auto_int8`` -> None (float32, as stored), ``torch.bfloat16`` or ``torch.qint8`` (dynamic int8
    linears, CPU only). ``auto``: bfloat16 where it runs fast (:func:`fast_bfloat16`), else float32;
    ``auto_int8``: the same, but int8 instead of float32 on a CPU."""
    import torch

    cpu = str(device).startswith("cpu")
    if name == "float32":
        return None
    if name == "int8":
        if not cpu:
            raise DeviceError(f"sample dtype int8 runs on a CPU only; use bfloat16 or auto on {device}")
        return torch.qint8
    if name == "bfloat16" or (name in ("auto", "auto_int8") and fast_bfloat16(device)):
        return torch.bfloat16
    if name == "auto":
        return None
    if name == "auto_int8":
        return torch.qint8 if cpu else None
    raise DeviceError(f"unknown dtype {name!r}: float32, bfloat16, auto, int8 or auto_int8")
