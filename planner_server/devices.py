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
