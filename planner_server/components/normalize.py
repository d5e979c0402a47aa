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

    def to(self, device) -> "Normalizer":
        return Normalizer(self.mean.to(device), self.std.to(device))

    @classmethod
    def from_state(cls, tensors: dict, prefix: str) -> "Normalizer":
        return cls(tensors[f"{prefix}.mean"], tensors[f"{prefix}.std"])


class TrajCodec:
    """Lays an option out for the diffuser: observations relative to the start state, then actions,
    flattened and normalized per element (each step and dim has its own mean and std), so the small
    within-option motion is not drowned by the spread of absolute positions across the world.

    ``encode(obs (B, H, S), act (B, H, A)) -> (B, H*(S+A))``; ``decode(x, start (B, S)) -> obs, act``.
    """

    def __init__(self, mean: torch.Tensor, std: torch.Tensor, horizon: int, state_dim: int, action_dim: int):
        self.mean, self.std = mean.float(), std.float().clamp_min(1e-3)
        self.h, self.s, self.a = horizon, state_dim, action_dim

    def _raw(self, obs, act):
        return torch.cat([obs - obs[:, :1], act], -1).flatten(1)

    @classmethod
    def fit(cls, obs: torch.Tensor, act: torch.Tensor) -> "TrajCodec":
        raw = torch.cat([obs - obs[:, :1], act], -1).flatten(1)
        return cls(raw.mean(0), raw.std(0), obs.shape[1], obs.shape[2], act.shape[2])

    def encode(self, obs, act):
        return (self._raw(obs, act) - self.mean) / self.std

    def decode(self, x, start):
        raw = (x * self.std + self.mean).view(-1, self.h, self.s + self.a)
        obs = raw[..., :self.s] + start[:, None]
        obs[:, 0] = start
        return obs, raw[..., self.s:]

    def state_dict(self, prefix: str) -> dict:
        return {f"{prefix}.mean": self.mean.contiguous(), f"{prefix}.std": self.std.contiguous()}

    def to(self, device) -> "TrajCodec":
        return TrajCodec(self.mean.to(device), self.std.to(device), self.h, self.s, self.a)

    @classmethod
    def from_state(cls, tensors: dict, prefix: str, horizon: int, state_dim: int, action_dim: int) -> "TrajCodec":
        return cls(tensors[f"{prefix}.mean"], tensors[f"{prefix}.std"], horizon, state_dim, action_dim)
