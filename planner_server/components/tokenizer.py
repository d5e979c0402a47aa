"""Skill tokenizer (paper section 4.1, Eq. 3): an observation-only sub-trajectory -> one of L tokens.

Two quantizers share one return contract (``QuantOut``):

- ``FSQ`` (finite scalar quantization): levels [8, 6, 5] give exactly 240 codes; no codebook to
  collapse, so the codebook and commitment terms of Eq. 3 vanish.
- ``EMAVectorQuantizer``: a learned codebook with EMA updates and dead-code re-seeding; Eq. 3's
  codebook term is replaced by the EMA update, the commitment term stays (``beta``).

Inputs are *normalized* windows (B, H, d); the planner owns normalization.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional

import torch
import torch.nn as nn
import torch.nn.functional as F

from planner_server.components.nn import linear_stack, mlp, run_linear_stack


@dataclass
class QuantOut:
    z_q: torch.Tensor        # (B, D) quantized latent (straight-through gradient)
    tokens: torch.Tensor     # (B,) int64 in [0, L)
    aux_loss: torch.Tensor   # scalar: codebook/commitment terms (0 for FSQ)


class FSQ(nn.Module):
    """Finite scalar quantization: each latent dim is bounded and rounded to one of ``levels[i]`` values."""

    def __init__(self, levels: List[int]):
        super().__init__()
        lv = torch.tensor(levels, dtype=torch.float32)
        self.register_buffer("levels", lv, persistent=False)
        basis = torch.cumprod(torch.tensor([1] + list(levels[:-1])), 0)
        self.register_buffer("basis", basis.to(torch.int64), persistent=False)
        self.dim = len(levels)
        self.codebook_size = int(torch.prod(lv).item())

    def bound(self, z: torch.Tensor) -> torch.Tensor:
        # map to [0, levels-1] continuously
        return (torch.tanh(z) + 1.0) * 0.5 * (self.levels - 1)

    def forward(self, z: torch.Tensor) -> QuantOut:
        zb = self.bound(z)
        zr = zb + (torch.round(zb) - zb).detach()
        idx = torch.round(zb).to(torch.int64)
        tokens = (idx * self.basis).sum(-1)
        z_q = zr / (self.levels - 1) * 2.0 - 1.0            # back to [-1, 1] for the decoder
        return QuantOut(z_q=z_q, tokens=tokens, aux_loss=z.new_zeros(()))

    def tokens(self, z: torch.Tensor) -> torch.Tensor:
        """``forward(z).tokens`` alone (the same operations, none of the decoder's inputs)."""
        return (torch.round(self.bound(z)).to(torch.int64) * self.basis).sum(-1)

    def code_latents(self) -> torch.Tensor:
        """(L, D) decoder inputs of every code, in token order."""
        t = torch.arange(self.codebook_size)
        idx = (t[:, None] // self.basis) % self.levels.to(torch.int64)
        return idx.float() / (self.levels - 1) * 2.0 - 1.0


class EMAVectorQuantizer(nn.Module):
    """VQ with an EMA codebook and dead-code re-seeding from the current batch."""

    def __init__(self, codebook_size: int, dim: int, beta: float = 0.25, decay: float = 0.99,
                 dead_threshold: float = 1e-3):
        super().__init__()
        self.codebook_size, self.dim, self.beta, self.decay = codebook_size, dim, beta, decay
        self.dead_threshold = dead_threshold
        self.register_buffer("codebook", torch.randn(codebook_size, dim) * 0.1)
        self.register_buffer("ema_count", torch.ones(codebook_size))
        self.register_buffer("ema_sum", self.codebook.clone())

    def forward(self, z: torch.Tensor) -> QuantOut:
        d = torch.cdist(z.detach(), self.codebook)
        tokens = d.argmin(-1)
        q = self.codebook[tokens]
        if self.training:
            with torch.no_grad():
                onehot = F.one_hot(tokens, self.codebook_size).type_as(z)
                self.ema_count.mul_(self.decay).add_(onehot.sum(0), alpha=1 - self.decay)
                self.ema_sum.mul_(self.decay).add_(onehot.t() @ z.detach(), alpha=1 - self.decay)
                n = self.ema_count.sum()
                count = (self.ema_count + 1e-5) / (n + self.codebook_size * 1e-5) * n
                self.codebook.copy_(self.ema_sum / count[:, None])
                dead = self.ema_count < self.dead_threshold * n / self.codebook_size * 10
                if dead.any():
                    pick = torch.randint(0, len(z), (int(dead.sum()),), device=z.device)
                    self.codebook[dead] = z.detach()[pick]
                    self.ema_sum[dead] = z.detach()[pick]
                    self.ema_count[dead] = 1.0
        commit = F.mse_loss(z, q.detach())
        z_q = z + (q - z).detach()
        return QuantOut(z_q=z_q, tokens=tokens, aux_loss=self.beta * commit)

    def tokens(self, z: torch.Tensor) -> torch.Tensor:
        """``forward(z).tokens`` alone, outside training (the same nearest code, no commitment term)."""
        return torch.cdist(z.detach(), self.codebook).argmin(-1)

    def code_latents(self) -> torch.Tensor:
        return self.codebook.clone()


def code_distance(windows: torch.Tensor, tokens: torch.Tensor, code_traj: torch.Tensor) -> torch.Tensor:
    """(B, H, d) normalized windows, their (B,) tokens and the (L, H, d) decoded code trajectories
    -> (B,) mean squared distance of each window to the trajectory of the code that names it."""
    return ((windows - code_traj[tokens]) ** 2).mean((-1, -2))


def stay_codes(code_traj_raw: torch.Tensor, points: torch.Tensor, radius: float) -> torch.Tensor:
    """(L, H, d) decoded code trajectories in raw skill units and (B, d) points -> (B, L) bool: the
    codes whose whole trajectory lies within ``radius`` of the point (the "stay" codes there)."""
    far = torch.linalg.norm(code_traj_raw[None] - points[:, None, None, :], dim=-1).amax(-1)   # (B, L)
    return far <= radius


class SkillTokenizer(nn.Module):
    """VQ-VAE over (B, H, d) normalized observation windows."""

    def __init__(self, horizon: int, obs_dim: int, hidden: int = 256, n_layers: int = 3,
                 quantizer: str = "vq", fsq_levels: Optional[List[int]] = None, codebook_size: int = 240,
                 latent_dim: int = 8, beta: float = 0.25):
        super().__init__()
        self.horizon, self.obs_dim = horizon, obs_dim
        if quantizer == "fsq":
            self.quant = FSQ(fsq_levels or [8, 6, 5])
            latent_dim = self.quant.dim
        elif quantizer == "vq":
            self.quant = EMAVectorQuantizer(codebook_size, latent_dim, beta=beta)
        else:
            raise ValueError(f"unknown quantizer {quantizer!r} (fsq or vq)")
        self.codebook_size = self.quant.codebook_size
        self.encoder = mlp(horizon * obs_dim, hidden, latent_dim, n_layers)
        self.decoder = mlp(latent_dim, hidden, horizon * obs_dim, n_layers)

    def encode(self, windows: torch.Tensor) -> QuantOut:
        return self.quant(self.encoder(windows.flatten(1)))

    @torch.no_grad()
    def tokens(self, windows: torch.Tensor) -> torch.Tensor:
        if not self.training:             # the planner's case: no mode switch (a walk over the modules),
            layers = linear_stack(self.encoder)           # the token alone, and the encoder's layers
            x = windows.flatten(1)                        # called without their modules' overhead
            return self.quant.tokens(self.encoder(x) if layers is None else run_linear_stack(layers, x))
        self.eval()
        out = self.encode(windows).tokens
        self.train()
        return out

    def decode(self, z_q: torch.Tensor) -> torch.Tensor:
        return self.decoder(z_q).view(-1, self.horizon, self.obs_dim)

    def forward(self, windows: torch.Tensor) -> dict:
        q = self.encode(windows)
        recon = self.decode(q.z_q)
        rec_loss = F.mse_loss(recon, windows)
        return {"loss": rec_loss + q.aux_loss, "recon_loss": rec_loss, "aux_loss": q.aux_loss,
                "tokens": q.tokens, "recon": recon}

    @torch.no_grad()
    def rest_tokens(self, points_n: torch.Tensor) -> torch.Tensor:
        """(B, d) normalized points -> (B,) token of a window resting at each point for H steps."""
        return self.tokens(points_n[:, None, :].expand(-1, self.horizon, -1).contiguous())

    @torch.no_grad()
    def code_trajectories(self) -> torch.Tensor:
        """(L, H, d) decoded trajectory of every code (normalized units)."""
        return self.decode(self.quant.code_latents())


def build_tokenizer(cfg, horizon: int, skill_dim: int) -> SkillTokenizer:
    """The tokenizer a ``TokenizerConfig`` describes."""
    return SkillTokenizer(horizon, skill_dim, hidden=cfg.hidden, n_layers=cfg.n_layers, quantizer=cfg.quantizer,
                          fsq_levels=list(cfg.fsq_levels), codebook_size=cfg.codebook_size,
                          latent_dim=cfg.latent_dim, beta=cfg.beta)
