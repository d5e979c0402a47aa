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


def product_gflops(rows: int = 320, width: int = 384, n_weights: int = 12, seconds: float = 0.25) -> float:
    """How fast this CPU multiplies float32 right now, on the calling thread's torch threads: GFLOPS
    of (rows, width) x (width, width) products cycling through ``n_weights`` weight matrices (12 of
    384 x 384 are 7 MB, more than a core's L2 here, as a decision's weights are), repeated for about
    ``seconds`` (the median of five slices). A shared machine's speed moves from minute to minute;
    benchmarks print this beside their figures so that runs at different moments can be read
    against each other."""
    import time

    import torch

    g = torch.Generator().manual_seed(0)
    x = torch.randn(rows, width, generator=g)
    ws = [torch.randn(width, width, generator=g) for _ in range(max(1, int(n_weights)))]
    flop = 2.0 * rows * width * width * len(ws)
    with torch.inference_mode():
        for w in ws:
            torch.mm(x, w)
        t0 = time.perf_counter()
        for w in ws:
            torch.mm(x, w)
        n = max(1, int(seconds / 5 / max(time.perf_counter() - t0, 1e-6)))
        rates = []
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(n):
                for w in ws:
                    torch.mm(x, w)
            rates.append(n * flop / (time.perf_counter() - t0) / 1e9)
    return float(sorted(rates)[2])
