"""Option diffuser (paper section 4.2): D(tau | s) over H-step observation-action sub-trajectories.

A DDPM with a short schedule (16 denoising steps by default) and an MLP denoiser conditioned on
(x_t, start state, step). It predicts the clean trajectory (``predict="x0"``, as Diffuser does for
Maze2D; better than noise prediction at 16 steps) or the noise (``predict="eps"``). Inputs are flat
normalized trajectories (B, H * (obs + act)); how a trajectory is laid out and normalized is the
planner's business (see ``planner_server.components.normalize.TrajCodec``).
"""
from __future__ import annotations

import math
from typing import List, Optional, Union

import torch
import torch.nn as nn
import torch.nn.functional as F

from planner_server.components.nn import Scripted, mlp, weights_key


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
               steps: Optional[int] = None, sampler: str = "ddpm") -> torch.Tensor:
        """One trajectory per row of ``cond`` (B, obs_dim) -> (B, x_dim), normalized units.

        ``noise`` (:meth:`noise_slices` draws, B, x_dim), if given, supplies every Gaussian draw
        (reproducible per row): the start x_T is ``noise[-1]``; DDPM adds ``noise[i]`` at step i > 0.
        ``sampler``: ``ddpm``, the posterior q(x_s | x_t, x0) of the trained chain (``steps + 1``
        draws, of which ``noise[0]`` is unused, kept so seeds keep their candidates); ``ddim``, its
        deterministic update with eta = 0 (one draw: x_T).
        The per-step constants (time embedding, update coefficients) come precomputed from
        :meth:`_schedule`, and the loop runs as one TorchScript function (:func:`_chain_impl`): the same
        operations, in the same order, as calling ``eps`` step by step (tested bit for bit).
        ``net_dtype`` (e.g. ``torch.bfloat16``) runs the denoiser network in that precision (a copy
        of its weights, cached; on a CPU, prepacked for oneDNN, which gives the same numbers as
        ``F.linear`` faster); the update arithmetic stays in float32.
        ``steps`` (default: all ``n_steps``) denoises in that many strided steps of the trained
        schedule (see :meth:`_schedule`).
        """
        k = self.n_steps if steps is None else int(steps)
        b = len(cond)
        need = self.noise_slices(k, sampler)
        if noise is None:
            noise = torch.randn(need, b, self.x_dim, generator=generator, device=cond.device)
        if tuple(noise.shape[:2]) != (need, b):
            raise ValueError(f"noise has shape {tuple(noise.shape)}; {sampler} with {k} steps for {b} rows "
                             f"needs ({need}, {b}, {self.x_dim})")
        sched = self._schedule(cond.device, k, sampler)
        if net_dtype == torch.qint8:
            return self._chain_int8(noise[-1], cond, noise, sched[0], sched[1])
        weights, biases, packed = self._layers(net_dtype, rows=b)
        return _chain(noise[-1], cond, noise, sched[0], sched[1], weights, biases,
                      net_dtype is not None, packed, self.predict == "x0")

    def _chain_int8(self, x, cond, noise, tembs, coefs) -> torch.Tensor:
        """:func:`_chain_impl`'s loop (the same :func:`_update`) with the network's linear layers
        dynamically quantized to int8 (``torch.ao.quantization.quantize_dynamic``: int8 weights,
        activations quantized per call, the products by the CPU's quantized engine) and everything
        else in float32, on a quantized copy of the network cached by :meth:`_cached`. Not
        bit-identical to float32: docs/method.md says what it costs and gives."""

        def quantized():
            import copy
            import warnings

            from torch.ao.quantization import quantize_dynamic

            with warnings.catch_warnings():         # torch 2.13 marks torch.ao.quantization deprecated
                warnings.simplefilter("ignore")
                return quantize_dynamic(copy.deepcopy(self.net).eval(), {nn.Linear}, dtype=torch.qint8)

        qnet = self._cached("_int8_cache", torch.qint8, quantized)
        b = cond.shape[0]
        for i in reversed(range(len(tembs))):
            h = qnet(torch.cat([x, cond, tembs[i].expand(b, -1)], -1)).float()
            x = _update(x, h, coefs[i], noise, i, self.predict == "x0")
        return x

    @staticmethod
    def noise_slices(steps: int, sampler: str = "ddpm") -> int:
        """How many (B, x_dim) Gaussian draws a ``steps``-step ``sampler`` run takes."""
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        return steps + 1 if sampler == "ddpm" else 1

    def _layers(self, dtype: Optional[torch.dtype], rows: int = 0) -> tuple:
        """The denoiser's weights and biases, as they are (``dtype`` None) or as a cached copy in
        ``dtype`` (dropped whenever the parameters change device, dtype or version), and whether
        the weights are prepacked for ``mkldnn._linear_pointwise`` (bfloat16 on a CPU whose torch
        has oneDNN; ``rows`` is the batch size the packing is tuned for, any size runs)."""
        lin = [m for m in self.net if isinstance(m, nn.Linear)]
        if dtype is None:
            return [m.weight for m in lin], [m.bias for m in lin], False

        @torch.no_grad()
        def converted():
            ws = [m.weight.detach().to(dtype) for m in lin]
            bs = [m.bias.detach().to(dtype) for m in lin]
            packed = _can_prepack(ws[0])
            if packed:
                ws = [torch.ops.mkldnn._reorder_linear_weight(w, max(1, rows)) for w in ws]
            return ws, bs, packed

        return self._cached("_layer_cache", dtype, converted)

    def _cached(self, slot: str, dtype, build):
        """``build()``, kept in ``slot`` until the network's parameters change (device, storage or
        version) or another ``dtype`` is asked for: the low-precision copies of the weights."""
        key = (dtype, weights_key(self.net))
        cache = self.__dict__.get(slot)
        if cache is None or cache[0] != key:
            cache = (key, build())
            self.__dict__[slot] = cache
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

    def _schedule(self, device, steps: Optional[int] = None, sampler: str = "ddpm") -> tuple:
        """Per denoising step i (0 = the last): the time embedding (1, t_emb) and the update's scalar
        coefficients [sqrt(abar_t), sqrt(1 - abar_t), c_x0, c_x, sigma] (0-d tensors), computed with
        the same operations as the step itself would (cached per device, step count and sampler).
        Step i maps x_t to c_x0 * x0_hat + c_x * x_t (+ sigma * noise[i] for i > 0).

        With fewer steps than trained, step j goes from timestep t = tau[j] to s = tau[j - 1] (to the
        clean trajectory for j = 0). ``ddpm``: the posterior q(x_s | x_t, x0) of that pair,
        alpha = abar_t / abar_s, beta = 1 - alpha, the same formulas with abar_prev = abar_s.
        ``ddim`` (eta = 0): x_s = sqrt(abar_s) x0_hat + sqrt(1 - abar_s) eps_hat, with eps_hat
        from x_t and x0_hat, so c_x = sqrt((1 - abar_s) / (1 - abar_t)) and sigma = 0."""
        k = self.n_steps if steps is None else int(steps)
        self.noise_slices(k, sampler)               # validates the sampler
        cache = self.__dict__.setdefault("_sched_cache", {})
        key = (str(device), k, sampler)          # the schedule's buffers are fixed at construction
        if key not in cache:
            tembs, coefs = [], []
            taus = self.sample_timesteps(k)
            one = torch.ones((), dtype=self.abar.dtype)
            for j, i in enumerate(taus):
                tembs.append(self._temb(torch.full((1,), i, dtype=torch.long, device=device)))
                ab = self.abar[i]
                if sampler == "ddim":
                    ab_prev = self.abar[taus[j - 1]] if j > 0 else one
                    c_x = ((1 - ab_prev) / (1 - ab)).sqrt()
                    coefs.append((ab.sqrt(), (1 - ab).sqrt(), ab_prev.sqrt() - ab.sqrt() * c_x, c_x,
                                  torch.zeros((), dtype=ab.dtype)))
                    continue
                if k == self.n_steps:       # the trained chain itself (kept bit-identical)
                    ab_prev, beta = self.abar_prev[i], self.betas[i]
                    alpha_sqrt = (1 - beta).sqrt()
                else:
                    ab_prev = self.abar[taus[j - 1]] if j > 0 else one
                    beta = 1 - ab / ab_prev
                    alpha_sqrt = (ab / ab_prev).sqrt()
                coefs.append((ab.sqrt(), (1 - ab).sqrt(), ab_prev.sqrt() * beta / (1 - ab),
                              alpha_sqrt * (1 - ab_prev) / (1 - ab), (beta * (1 - ab_prev) / (1 - ab)).sqrt()))
            cache[key] = ([t.to(device) for t in tembs], [[v.to(device) for v in c] for c in coefs])
        return cache[key]


SAMPLERS = ("ddpm", "ddim")


def _can_prepack(w: torch.Tensor) -> bool:
    """Whether ``w`` (a bfloat16 CPU weight) can be prepacked for oneDNN's linear: torch built with
    mkldnn, on a CPU that runs bfloat16 products natively (elsewhere F.linear is left to choose)."""
    if w.device.type != "cpu" or w.dtype != torch.bfloat16 or not torch.backends.mkldnn.is_available():
        return False
    ops = torch.ops.mkldnn
    if not (hasattr(ops, "_reorder_linear_weight") and hasattr(ops, "_linear_pointwise")):
        return False
    from planner_server.devices import fast_bfloat16

    return fast_bfloat16("cpu")


def _chain_impl(x: torch.Tensor, cond: torch.Tensor, noise: torch.Tensor, tembs: List[torch.Tensor],
                coefs: List[List[torch.Tensor]], weights: List[torch.Tensor], biases: List[torch.Tensor],
                low_precision: bool, packed: bool, predict_x0: bool) -> torch.Tensor:
    """Denoise x (B, x_dim) from step len(tembs) - 1 down to 0; the network is the MLP
    (weights, biases) with SiLU between layers, in the weights' dtype when ``low_precision``."""
    b = cond.shape[0]
    n_layers = len(weights)
    no_scalars: List[Optional[Union[int, float, complex]]] = []
    for jj in range(len(tembs)):
        i = len(tembs) - 1 - jj
        h = torch.cat([x, cond, tembs[i].expand(b, -1)], -1)
        if low_precision:
            h = h.to(weights[0].dtype)
        for j in range(n_layers):
            if packed:
                h = torch.ops.mkldnn._linear_pointwise(h, weights[j], biases[j], "none", no_scalars, "")
            else:
                h = F.linear(h, weights[j], biases[j])
            if j < n_layers - 1:
                h = F.silu(h)
        x = _update(x, h.float(), coefs[i], noise, i, predict_x0)
    return x


def _update(x: torch.Tensor, h: torch.Tensor, coef: List[torch.Tensor], noise: torch.Tensor, i: int,
            predict_x0: bool) -> torch.Tensor:
    """One denoising step from x_t (B, x_dim) and the network's float32 output ``h`` to the next
    x: x0_hat (``h`` itself, or recovered from the predicted noise), clamped, then c_x0 * x0_hat +
    c_x * x_t (+ sigma * noise[i] for i > 0 where the sampler draws); ``coef`` is :meth:`_schedule`'s
    [sqrt(abar_t), sqrt(1 - abar_t), c_x0, c_x, sigma] for step i."""
    sqrt_ab, sqrt_1m_ab, c_x0, c_x, sigma = coef[0], coef[1], coef[2], coef[3], coef[4]
    if predict_x0:
        x0 = h
    else:
        x0 = (x - sqrt_1m_ab * h) / sqrt_ab
    x0 = x0.clamp(-6.0, 6.0)
    mean = c_x0 * x0 + c_x * x
    if i > 0 and noise.shape[0] > 1:
        return mean + sigma * noise[i]
    return mean


_chain = Scripted(_chain_impl)


def build_diffuser(cfg, horizon: int, state_dim: int, action_dim: int) -> OptionDiffuser:
    """The diffuser a ``DiffuserConfig`` describes."""
    return OptionDiffuser(horizon, state_dim, action_dim, hidden=cfg.hidden, n_layers=cfg.n_layers,
                          n_steps=cfg.n_steps, predict=cfg.predict)
