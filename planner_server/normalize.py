"""Per-dimension affine normalization, stored with the weights (safetensors tensors)."""
from __future__ import annotations

import torch


class Normalizer:
    def __init__(self, mean: torch.Tensor, std: torch.Tensor):
        self.mean = mean.float()
        self.std = std.float().clamp_min(1e-6)

    @classmethod
    def fit(cls, x: torch.Tensor) -> "Normalizer":
        x = x.reshape(-1, x.shape[-1]).float()
        return cls(x.mean(0), x.std(0))

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def inverse(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean

    def state_dict(self, prefix: str) -> dict:
        return {f"{prefix}.mean": self.mean.contiguous(), f"{prefix}.std": self.std.contiguous()}

    @classmethod
    def from_state(cls, tensors: dict, prefix: str) -> "Normalizer":
        return cls(tensors[f"{prefix}.mean"], tensors[f"{prefix}.std"])
