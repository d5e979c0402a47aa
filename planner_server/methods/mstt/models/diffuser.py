"""Option diffuser (paper section 4.2): D(tau | s) over H-step observation-action sub-trajectories.

A DDPM with a short schedule (16 denoising steps by default) and an MLP denoiser conditioned on
(x_t, start state, step). It predicts the clean trajectory (``predict="x0"``, as Diffuser does for
Maze2D; better than noise prediction at 16 steps) or the noise (``predict="eps"``). Inputs are flat
normalized trajectories (B, H * (obs + act)); how a trajectory is laid out and normalized is the
planner's business (see ``planner_server.normalize.TrajCodec``).
"""
from __future__ import annotations

import math
from typing import Optional

import torch
import torch.nn as nn
import torch.nn.functional as F

from planner_server.nn import mlp


def cosine_betas(n_steps: int, s: float = 0.008) -> torch.Tensor:
    t = torch.linspace(0, n_steps, n_steps + 1) / n_steps
    abar = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    abar = abar / abar[0]
    betas = 1 - abar[1:] / abar[:-1]
    return betas.clamp(1e-5, 0.999)


class OptionDiffuser(nn.Module):
    def __init__(self, horizon: int, obs_dim: int, act_dim: int, hidden: int = 256, n_layers: int = 4,
                 n_steps: int = 16, t_emb: int = 32, predict: str = "x0"):
        super().__init__()
        if predict not in ("x0", "eps"):
            raise ValueError(f"predict must be 'x0' or 'eps', got {predict!r}")
        self.predict = predict
        self.horizon, self.obs_dim, self.act_dim, self.n_steps = horizon, obs_dim, act_dim, n_steps
        self.x_dim = horizon * (obs_dim + act_dim)
        self.t_emb = t_emb
        self.net = mlp(self.x_dim + obs_dim + t_emb, hidden, self.x_dim, n_layers)
        betas = cosine_betas(n_steps)
        alphas = 1 - betas
        abar = torch.cumprod(alphas, 0)
        self.register_buffer("betas", betas, persistent=False)
        self.register_buffer("alphas", alphas, persistent=False)
        self.register_buffer("abar", abar, persistent=False)
        self.register_buffer("abar_prev", torch.cat([torch.ones(1), abar[:-1]]), persistent=False)

    def _temb(self, t: torch.Tensor) -> torch.Tensor:
        half = self.t_emb // 2
        f = torch.exp(-math.log(1000.0) * torch.arange(half, device=t.device) / half)
        a = t.float()[:, None] * f[None] * (1000.0 / self.n_steps)
        return torch.cat([a.sin(), a.cos()], -1)

    def eps(self, x_t: torch.Tensor, cond: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([x_t, cond, self._temb(t)], -1))

    def loss(self, x0: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        b = len(x0)
        t = torch.randint(0, self.n_steps, (b,), device=x0.device)
        noise = torch.randn_like(x0)
        ab = self.abar[t][:, None]
        x_t = ab.sqrt() * x0 + (1 - ab).sqrt() * noise
        out = self.eps(x_t, cond, t)
        return F.mse_loss(out, x0 if self.predict == "x0" else noise)

    @torch.inference_mode()
    def sample(self, cond: torch.Tensor, generator: Optional[torch.Generator] = None,
               noise: Optional[torch.Tensor] = None, net_dtype: Optional[torch.dtype] = None,
               steps: Optional[int] = None) -> torch.Tensor:
        """One trajectory per row of ``cond`` (B, obs_dim) -> (B, x_dim), normalized units.

        ``noise`` (n_steps + 1, B, x_dim), if given, supplies every Gaussian draw (reproducible per row).
        The arithmetic is the DDPM posterior step; the per-step constants (time embedding, posterior
        coefficients) come precomputed from :meth:`_schedule` and the network's layers are applied
        directly, which gives the same numbers as calling ``eps`` with less per-step overhead.
        ``net_dtype`` (e.g. ``torch.bfloat16``) runs the denoiser network in that precision (a copy
        of its weights, cached); the posterior arithmetic stays in float32.
        ``steps`` (default: all ``n_steps``) denoises in that many strided steps of the trained
        schedule (see :meth:`_schedule`); ``noise`` then holds ``steps + 1`` draws per row.
        """
        k = self.n_steps if steps is None else int(steps)
        b = len(cond)
        if noise is None:
            noise = torch.randn(k + 1, b, self.x_dim, generator=generator, device=cond.device)
        if tuple(noise.shape[:2]) != (k + 1, b):
            raise ValueError(f"noise has shape {tuple(noise.shape)}; {k} steps for {b} rows need ({k + 1}, {b}, {self.x_dim})")
        sched = self._schedule(cond.device, k)
        layers = self._layers(net_dtype)
        x = noise[k]
        for i in reversed(range(k)):
            temb, sqrt_ab, sqrt_1m_ab, c_x0, c_x, sigma = sched[i]
            h = torch.cat([x, cond, temb.expand(b, -1)], -1)
            if net_dtype is not None:
                h = h.to(net_dtype)
            for j, (w, bias) in enumerate(layers):
                h = F.linear(h, w, bias)
                if j < len(layers) - 1:
                    h = F.silu(h)
            h = h.float()
            x0 = h if self.predict == "x0" else (x - sqrt_1m_ab * h) / sqrt_ab
            x0 = x0.clamp(-6, 6)
            mean = c_x0 * x0 + c_x * x
            x = mean + sigma * noise[i] if i > 0 else mean
        return x

    def _layers(self, dtype: Optional[torch.dtype]) -> list:
        """The denoiser's (weight, bias) pairs, as they are (``dtype`` None) or as a cached copy in
        ``dtype`` (dropped whenever the parameters change device, dtype or version)."""
        lin = [m for m in self.net if isinstance(m, nn.Linear)]
        if dtype is None:
            return [(m.weight, m.bias) for m in lin]
        key = (dtype, lin[0].weight.device, tuple(p._version for m in lin for p in (m.weight, m.bias)))
        cache = self.__dict__.get("_layer_cache")
        if cache is None or cache[0] != key:
            with torch.no_grad():
                cache = (key, [(m.weight.detach().to(dtype), m.bias.detach().to(dtype)) for m in lin])
            self.__dict__["_layer_cache"] = cache
        return cache[1]

    def sample_timesteps(self, steps: int) -> list:
        """The trained timesteps a ``steps``-step sampler visits, ascending: all of them when
        ``steps == n_steps``, else ``steps`` of them evenly spread from 0 to ``n_steps - 1``."""
        if not 1 <= steps <= self.n_steps:
            raise ValueError(f"sampling steps must be in [1, {self.n_steps}] (the trained schedule), got {steps}")
        if steps == self.n_steps:
            return list(range(self.n_steps))
        if steps == 1:
            return [self.n_steps - 1]
        return [int(round(v)) for v in torch.linspace(0, self.n_steps - 1, steps).tolist()]

    def _schedule(self, device, steps: Optional[int] = None) -> list:
        """Per denoising step: the time embedding (1, t_emb) and the posterior's scalar coefficients,
        computed with the same operations as the step itself would (cached per device and step count).

        With fewer steps than trained, step j goes from timestep t = tau[j] to s = tau[j - 1] (to the
        clean trajectory for j = 0) by the DDPM posterior q(x_s | x_t, x0) of that pair:
        alpha = abar_t / abar_s, beta = 1 - alpha, the same formulas with abar_prev = abar_s."""
        k = self.n_steps if steps is None else int(steps)
        cache = self.__dict__.setdefault("_sched_cache", {})
        key = (str(device), k)          # the schedule's buffers are fixed at construction
        if key not in cache:
            out = []
            taus = self.sample_timesteps(k)
            for j, i in enumerate(taus):
                temb = self._temb(torch.full((1,), i, dtype=torch.long, device=device))
                if k == self.n_steps:       # the trained chain itself (kept bit-identical)
                    ab, ab_prev, beta = self.abar[i], self.abar_prev[i], self.betas[i]
                    alpha_sqrt = (1 - beta).sqrt()
                else:
                    ab = self.abar[i]
                    ab_prev = self.abar[taus[j - 1]] if j > 0 else torch.ones((), dtype=ab.dtype)
                    beta = 1 - ab / ab_prev
                    alpha_sqrt = (ab / ab_prev).sqrt()
                out.append((temb, ab.sqrt(), (1 - ab).sqrt(), ab_prev.sqrt() * beta / (1 - ab),
                            alpha_sqrt * (1 - ab_prev) / (1 - ab), (beta * (1 - ab_prev) / (1 - ab)).sqrt()))
            out = [tuple(v.to(device) for v in step) for step in out]
            cache[key] = out
        return cache[key]


def build_diffuser(cfg, horizon: int, state_dim: int, action_dim: int) -> OptionDiffuser:
    """The diffuser a ``DiffuserConfig`` describes."""
    return OptionDiffuser(horizon, state_dim, action_dim, hidden=cfg.hidden, n_layers=cfg.n_layers,
                          n_steps=cfg.n_steps, predict=cfg.predict)
