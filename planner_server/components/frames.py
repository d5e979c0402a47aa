"""The frame encoder of the pixel methods (MSTT on pixels, the ID baseline, Diffuser on pixels): a
small CNN per 64x64 RGB frame, trained without any position signal on reconstruction, inverse
dynamics and a temporal contrastive term, and its training loop. Pure computation, no I/O.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from planner_server.components.config import Config
from planner_server.components.training import progress_bar

IMG = 64


class FrameEncoder(nn.Module):
    """(B, 64, 64, 3) uint8 frames -> (B, latent_dim). Heads used in training only: a 16x16 colour
    reconstruction (what the view looks like) and inverse dynamics over consecutive latents (what
    the agent did), so the latent keeps both where the agent is and which way it looks."""

    def __init__(self, latent_dim: int = 16, width: int = 32, recon: int = 16, n_actions: int = 3):
        super().__init__()
        self.latent_dim, self.recon = latent_dim, recon
        w = width
        self.conv = nn.Sequential(
            nn.Conv2d(3, w // 2, 5, 2, 2), nn.SiLU(),        # 32
            nn.Conv2d(w // 2, w, 3, 2, 1), nn.SiLU(),        # 16
            nn.Conv2d(w, w, 3, 2, 1), nn.SiLU(),             # 8
            nn.Conv2d(w, w, 3, 2, 1), nn.SiLU(),             # 4
        )
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(w * 16, 128), nn.SiLU(), nn.Linear(128, latent_dim))
        self.decoder = nn.Sequential(nn.Linear(latent_dim, 256), nn.SiLU(), nn.Linear(256, 3 * recon * recon))
        self.inverse = nn.Sequential(nn.Linear(2 * latent_dim, 128), nn.SiLU(), nn.Linear(128, n_actions))

    @staticmethod
    def prep(frames: torch.Tensor) -> torch.Tensor:
        """uint8 (B, 64, 64, 3) or (B, 12288) -> float (B, 3, 64, 64) in [-1, 1]."""
        x = frames.reshape(-1, IMG, IMG, 3).permute(0, 3, 1, 2).float()
        return x / 127.5 - 1.0

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(self.prep(frames)))

    def losses(self, f0: torch.Tensor, f1: torch.Tensor, actions: torch.Tensor, w_inv: float = 0.5,
               fk: Optional[torch.Tensor] = None, w_time: float = 0.0, tau: float = 0.1) -> dict:
        """Reconstruction of the frames at ``recon`` px, inverse dynamics (f0, f1) -> action, and
        (``w_time`` > 0) a temporal InfoNCE term: ``fk``, a frame a few steps after f0, must be
        nearer to f0 than the other frames of the batch are — the data's time stands in for place,
        so the latent learns *where* (no position is read)."""
        frames = [f0, f1] + ([fk] if fk is not None and w_time > 0 else [])
        z = self(torch.cat(frames))
        parts = z.split(len(f0))
        z0, z1 = parts[0], parts[1]
        target = F.adaptive_avg_pool2d(self.prep(torch.cat(frames)), self.recon).flatten(1)
        rec = F.mse_loss(self.decoder(z), target)
        logits = self.inverse(torch.cat([z0, z1], 1))
        inv = F.cross_entropy(logits, actions)
        acc = (logits.argmax(1) == actions).float().mean()
        out = {"recon": rec, "inverse": inv, "inverse_acc": acc}
        loss = rec + w_inv * inv
        if len(parts) == 3:
            a, b = F.normalize(z0, dim=1), F.normalize(parts[2], dim=1)
            sim = a @ b.t() / tau
            labels = torch.arange(len(a))
            nce = 0.5 * (F.cross_entropy(sim, labels) + F.cross_entropy(sim.t(), labels))
            loss = loss + w_time * nce
            out["time_nce"] = nce
        out["loss"] = loss
        return out


def as_frames(a, state_dim: int) -> np.ndarray:
    """Pixels in any layout ((N, 12288), (N, 64, 64, 3), float or uint8) -> (N, state_dim) uint8."""
    a = np.asarray(a)
    if a.dtype != np.uint8:
        a = np.clip(np.rint(a), 0, 255).astype(np.uint8)
    a = a.reshape(len(a), -1)
    if a.shape[1] != state_dim:
        raise ValueError(f"frames must have {state_dim} pixels each, got {a.shape[1]}")
    return a


@torch.no_grad()
def encode_frames(enc: FrameEncoder, frames: np.ndarray, batch: int = 512) -> np.ndarray:
    """(N, 12288) or (N, 64, 64, 3) pixels -> (N, latent_dim) float32 latents (raw, not normalized)."""
    was = enc.training
    enc.eval()
    out = []
    for k in range(0, len(frames), batch):
        out.append(enc(torch.as_tensor(np.ascontiguousarray(frames[k:k + batch], dtype=np.uint8))).numpy())
    enc.train(was)
    return np.concatenate(out).astype(np.float32) if out else np.zeros((0, enc.latent_dim), np.float32)


@dataclass
class EncoderConfig(Config):
    latent_dim: int = 16
    width: int = 32
    steps: int = 1500
    batch: int = 128
    lr: float = 1e-3
    w_inverse: float = 0.5
    w_time: float = 0.5           # temporal InfoNCE (frames 1..time_window steps apart are positives)
    time_window: int = 4


def train_encoder(frames: np.ndarray, actions: np.ndarray, valid: np.ndarray, cfg: EncoderConfig, seed: int,
                  progress: bool = True) -> tuple:
    """frames (N+1, 12288) uint8, actions (N,) int, valid (N,) -> (encoder, stats)."""
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    enc = FrameEncoder(cfg.latent_dim, cfg.width)
    opt = torch.optim.Adam(enc.parameters(), lr=cfg.lr)
    idx = np.nonzero(valid)[0]
    # positives for the temporal term: k in 1..time_window steps later along valid steps only
    k_max = max(1, cfg.time_window)
    ok = valid.astype(np.int64)
    c = np.concatenate([[0], np.cumsum(ok)])
    reach = np.zeros(len(valid), np.int64)           # how many valid steps follow t contiguously (capped)
    for k in range(1, k_max + 1):
        t = np.arange(len(valid))
        good = (t + k <= len(valid)) & ((c[np.minimum(t + k, len(valid))] - c[t]) == k)
        reach[good] = k
    fr = torch.as_tensor(frames)
    act = torch.as_tensor(actions, dtype=torch.long)
    reach_t = torch.as_tensor(reach)
    bar = progress_bar(cfg.steps, "encoder", progress, unit="step")
    stats = {}
    for step in range(cfg.steps):
        b = torch.as_tensor(idx)[torch.randint(len(idx), (cfg.batch,), generator=g)]
        kk = 1 + (torch.rand(len(b), generator=g) * reach_t[b]).long()       # 1..reach steps later
        out = enc.losses(fr[b], fr[b + 1], act[b], cfg.w_inverse, fk=fr[b + kk], w_time=cfg.w_time)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        if step % 50 == 0 or step == cfg.steps - 1:
            stats = {k: round(float(v.detach()), 5) for k, v in out.items()}
            bar.set_postfix(recon=stats["recon"], inv_acc=stats["inverse_acc"])
        bar.update(1)
    bar.close()
    return enc, stats
