"""Diffuser's temporal U-Net (Janner et al. 2022), its sampler, the per-dimension normalizer, the
inpainting condition and the fine-tuning loop on an observation-only demo, in compact torch (the
state Diffuser and Diffuser on pixels share them).

The network denoises a whole trajectory ``x`` (B, H, A+S) laid out as [actions, observations] per
step (the original layout), normalized per dimension to [-1, 1]. It predicts x0 (the original's
``predict_epsilon=False`` for Maze2D). Conditioning is inpainting: the observation channels of the
first step (the start state) and of the last step (the goal state) are overwritten after every
denoising step, and in training on the noised input, as in the original.
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Sequence

import torch
from torch import nn

import numpy as np

from planner_server.components.training import autocast, ema_update, progress_bar


class SinusoidalEmb(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        f = torch.exp(torch.arange(half, dtype=torch.float32) * (-math.log(10000.0) / (half - 1)))
        e = t.float()[:, None] * f[None]
        return torch.cat([e.sin(), e.cos()], -1)


class ConvBlock(nn.Sequential):
    def __init__(self, cin: int, cout: int, k: int, groups: int = 8):
        super().__init__(nn.Conv1d(cin, cout, k, padding=k // 2), nn.GroupNorm(min(groups, cout), cout), nn.Mish())


class ResTemporalBlock(nn.Module):
    def __init__(self, cin: int, cout: int, emb: int, k: int = 5):
        super().__init__()
        self.b1, self.b2 = ConvBlock(cin, cout, k), ConvBlock(cout, cout, k)
        self.time = nn.Sequential(nn.Mish(), nn.Linear(emb, cout))
        self.skip = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x, e):
        return self.b2(self.b1(x) + self.time(e)[:, :, None]) + self.skip(x)


class TemporalUnet(nn.Module):
    """(B, H, C) x, (B,) t -> (B, H, C); H must be divisible by 2**(len(dim_mults)-1)."""

    def __init__(self, horizon: int, channels: int, dim: int = 32, dim_mults: Sequence[int] = (1, 2, 4)):
        super().__init__()
        dims = [channels] + [dim * m for m in dim_mults]
        pairs = list(zip(dims[:-1], dims[1:]))
        self.horizon, self.channels = horizon, channels
        if horizon % (2 ** (len(pairs) - 1)):
            raise ValueError(f"horizon {horizon} must be divisible by {2 ** (len(pairs) - 1)}")
        emb = dim
        self.time = nn.Sequential(SinusoidalEmb(dim), nn.Linear(dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, dim))
        self.downs = nn.ModuleList()
        for i, (a, b) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.downs.append(nn.ModuleList([ResTemporalBlock(a, b, emb), ResTemporalBlock(b, b, emb),
                                             nn.Conv1d(b, b, 3, 2, 1) if not last else nn.Identity()]))
        mid = dims[-1]
        self.mid1, self.mid2 = ResTemporalBlock(mid, mid, emb), ResTemporalBlock(mid, mid, emb)
        self.ups = nn.ModuleList()
        for i, (a, b) in enumerate(reversed(pairs[1:])):
            self.ups.append(nn.ModuleList([ResTemporalBlock(b * 2, a, emb), ResTemporalBlock(a, a, emb),
                                           nn.ConvTranspose1d(a, a, 4, 2, 1)]))
        self.final = nn.Sequential(ConvBlock(dim, dim, 5), nn.Conv1d(dim, channels, 1))

    def forward(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        x = x.transpose(1, 2)
        e = self.time(t)
        hs = []
        for r1, r2, down in self.downs:
            x = r2(r1(x, e), e)
            hs.append(x)
            x = down(x)
        x = self.mid2(self.mid1(x, e), e)
        for r1, r2, up in self.ups:
            x = torch.cat([x, hs.pop()], 1)
            x = up(r2(r1(x, e), e))
        return self.final(x).transpose(1, 2)


def cosine_betas(n: int, s: float = 0.008) -> torch.Tensor:
    x = torch.linspace(0, n, n + 1, dtype=torch.float64)
    ac = torch.cos(((x / n) + s) / (1 + s) * math.pi * 0.5) ** 2
    ac = ac / ac[0]
    return (1 - ac[1:] / ac[:-1]).clamp(0, 0.999).float()


class GaussianDiffusion(nn.Module):
    """DDPM over trajectories with x0 prediction, clipped to [-1, 1], and inpainted conditions.

    ``cond``: {step index: (B, S) normalized observation} applied to the observation channels.
    """

    def __init__(self, net: TemporalUnet, action_dim: int, n_steps: int):
        super().__init__()
        self.net, self.action_dim, self.n_steps = net, action_dim, n_steps
        b = cosine_betas(n_steps)
        a = 1 - b
        ac = torch.cumprod(a, 0)
        acp = torch.cat([torch.ones(1), ac[:-1]])
        for k, v in {"betas": b, "ac": ac, "sqrt_ac": ac.sqrt(), "sqrt_1mac": (1 - ac).sqrt(),
                     "post_var": b * (1 - acp) / (1 - ac),
                     "post_c0": b * acp.sqrt() / (1 - ac), "post_ct": (1 - acp) * a.sqrt() / (1 - ac)}.items():
            self.register_buffer(k, v, persistent=False)

    def inpaint(self, x: torch.Tensor, cond: Dict[int, torch.Tensor]) -> torch.Tensor:
        x = x.clone()
        for i, v in cond.items():
            x[:, i, self.action_dim:] = v
        return x

    def loss(self, x0: torch.Tensor, cond: Dict[int, torch.Tensor], weight: Optional[torch.Tensor] = None,
             t: Optional[torch.Tensor] = None) -> torch.Tensor:
        """x0-prediction MSE; ``weight`` (C,) or (B, H, C) masks channels (e.g. no actions)."""
        b = len(x0)
        t = torch.randint(0, self.n_steps, (b,)) if t is None else t
        noise = torch.randn_like(x0)
        xt = self.sqrt_ac[t][:, None, None] * x0 + self.sqrt_1mac[t][:, None, None] * noise
        xt = self.inpaint(xt, cond)
        pred = self.inpaint(self.net(xt, t).float(), cond)     # float32 under a bfloat16 autocast
        err = (pred - x0) ** 2
        if weight is not None:
            w = weight.expand_as(err)
            return (err * w).sum() / w.sum().clamp_min(1.0)
        return err.mean()

    @torch.no_grad()
    def sample(self, shape, cond: Dict[int, torch.Tensor], generator: Optional[torch.Generator] = None,
               n_steps: Optional[int] = None) -> torch.Tensor:
        """Ancestral DDPM sampling; ``n_steps`` < training steps uses an evenly strided subset
        (DDPM posterior between the kept steps)."""
        x = self.inpaint(torch.randn(shape, generator=generator), cond)
        k = self.n_steps if not n_steps else min(int(n_steps), self.n_steps)
        ts = torch.linspace(self.n_steps - 1, 0, k).round().long().unique_consecutive()
        for j, t in enumerate(ts):
            tt = torch.full((shape[0],), int(t), dtype=torch.long)
            x0 = self.net(x, tt).clamp(-1, 1)
            if j == len(ts) - 1:
                x = self.inpaint(x0, cond)
                break
            tp = int(ts[j + 1])
            ac_t, ac_p = self.ac[t], self.ac[tp]
            # posterior q(x_tp | x_t, x0) for a jump t -> tp
            beta = 1 - ac_t / ac_p
            mean = (ac_p.sqrt() * beta / (1 - ac_t)) * x0 + ((1 - ac_p) * (1 - beta).sqrt() / (1 - ac_t)) * x
            var = beta * (1 - ac_p) / (1 - ac_t)
            x = mean + var.clamp_min(1e-20).sqrt() * torch.randn(shape, generator=generator)
            x = self.inpaint(x, cond)
        return x


class Limits:
    """Per-dimension min-max to [-1, 1] (the original's LimitsNormalizer)."""

    def __init__(self, lo: torch.Tensor, hi: torch.Tensor):
        self.lo, self.hi = lo.float(), torch.maximum(hi.float(), lo.float() + 1e-6)

    def __call__(self, x):
        return (x - self.lo) / (self.hi - self.lo) * 2 - 1

    def inverse(self, x):
        return (x + 1) / 2 * (self.hi - self.lo) + self.lo

    def state_dict(self, p):
        return {f"{p}.lo": self.lo.contiguous(), f"{p}.hi": self.hi.contiguous()}

    @classmethod
    def from_state(cls, t, p):
        return cls(t[f"{p}.lo"], t[f"{p}.hi"])


def inpaint_cond(x: torch.Tensor, a: int):
    """The inpainting condition of a window ``x`` (B, H, A+S): its first and last steps' observation
    channels (after the first ``a`` action channels)."""
    return {0: x[:, 0, a:], x.shape[1] - 1: x[:, -1, a:]}


def fit_windows(model, opt, lim, traj: torch.Tensor, idx: torch.Tensor, starts: torch.Tensor, a_dim: int,
                weight: torch.Tensor, steps: int, batch: int, g: torch.Generator, label: str, show: bool,
                dtype=None, sched=None, ema=None, ema_decay: float = 0.0, ema_start: int = 0,
                blank_actions: bool = False) -> list:
    """The diffusion training loop: ``steps`` batches of windows ``traj[start + idx]`` (``start`` drawn
    from ``starts`` by ``g``, normalized by ``lim``), start and end inpainted, the x0 loss weighted per
    channel by ``weight``; with ``blank_actions`` the first ``a_dim`` channels (the actions a demo does
    not have) are set to mid-range. Optional: CPU autocast ``dtype``, a scheduler, an EMA copy of the
    network (``ema_decay`` from step ``ema_start``, the weights themselves before). Returns the losses."""
    bar = progress_bar(steps, label, show)
    losses = []
    for i in range(steps):
        st = starts[torch.randint(len(starts), (batch,), generator=g)]
        x0 = lim(traj[st[:, None] + idx[None]])
        if blank_actions:
            x0[..., :a_dim] = 0.0
        with autocast(dtype):
            loss = model.loss(x0, inpaint_cond(x0, a_dim), weight=weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if sched is not None:
            sched.step()
        if ema is not None:
            ema_update(ema, model.net, ema_decay if i >= ema_start else 0.0)
        losses.append(loss.item())
        if i % 100 == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-100:]):.4f}")
        bar.update(1)
    bar.close()
    return losses


def finetune_on_demo(model, opt, lim, traj: torch.Tensor, idx: torch.Tensor, n_starts: int, a_dim: int,
                     weight: torch.Tensor, steps: int, batch: int, g: torch.Generator, label: str, show: bool,
                     dtype=None) -> list:
    """Diffuser_t's fine-tuning: windows of the demo's trajectory from every start, the actions (which
    a demo does not have) blanked and weighted out of the loss by ``weight``; returns the losses."""
    return fit_windows(model, opt, lim, traj, idx, torch.arange(n_starts), a_dim, weight, steps, batch, g, label,
                       show, dtype=dtype, blank_actions=True)
