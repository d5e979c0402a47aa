"""Networks of MSTT on pixels: a small CNN per frame (the frame encoder), trained without any
position signal, and the option tables built on its latents. Pure computation, no I/O."""
from __future__ import annotations

from typing import Optional

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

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


def knn(query: np.ndarray, keys: np.ndarray, k: int) -> np.ndarray:
    """(Q, d), (K, d) -> (Q, k) indices of the k nearest keys, nearest first."""
    d = ((query[:, None, :] - keys[None, :, :]) ** 2).sum(-1) if len(query) * len(keys) < 4e6 else \
        torch.cdist(torch.as_tensor(query), torch.as_tensor(keys)).numpy() ** 2
    k = min(k, keys.shape[0])
    idx = np.argpartition(d, k - 1, axis=1)[:, :k]
    order = np.take_along_axis(d, idx, 1).argsort(1)
    return np.take_along_axis(idx, order, 1)


def masked_values(succ: np.ndarray, tokens: np.ndarray, ret: np.ndarray, terminal: np.ndarray, mask: np.ndarray,
                  gamma_h: float, iters: int = 200, tol: float = 1e-7, dead_end: Optional[np.ndarray] = None) -> np.ndarray:
    """The masked Bellman backup (paper Eq. 1-2) solved on the dataset's option graph.

    Option i earns ``ret[i]`` (its discounted in-option reward) and ends where the options
    ``succ[i]`` (K nearest starts, -1 = no successor in that slot) begin; under mask ``m`` only successors whose token the mask admits
    may follow: ``Q_m(i) = ret_i + gamma^H max_{j in succ(i), m[tok_j]} Q_m(j)``; with no admitted
    successor, or after a terminal option, nothing follows (``dead_end`` value, 0 by default).
    Returns (n_options,) values.
    """
    feas = (succ >= 0) & mask[tokens][np.maximum(succ, 0)]   # (N, K) successor kept and admitted (-1: none)
    succ = np.maximum(succ, 0)
    any_feas = feas.any(1)
    cont = (~terminal) & any_feas
    dead = np.zeros(len(ret)) if dead_end is None else dead_end
    q = ret.astype(np.float64).copy()
    for _ in range(iters):
        nxt = np.where(feas, q[succ], -np.inf).max(1)
        new = ret + np.where(cont, gamma_h * np.where(np.isfinite(nxt), nxt, 0.0), np.where(terminal, 0.0, gamma_h * dead))
        if np.max(np.abs(new - q)) < tol:
            q = new
            break
        q = new
    return q
