"""Diffuser on states: the network for a config, the knot times of a plan, and how a position-only
demo becomes states (velocities from position differences). Pure computation, no I/O."""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
import torch

from planner_server.components.unet import GaussianDiffusion, TemporalUnet
from planner_server.methods.diffuser.config import DiffuserConfig
from shared.specs import WorldSpec


def build(cfg: DiffuserConfig, spec: WorldSpec) -> GaussianDiffusion:
    net = TemporalUnet(cfg.knots, spec.action_dim + spec.state_dim, cfg.dim, cfg.dim_mults)
    return GaussianDiffusion(net, spec.action_dim, cfg.n_diffusion)


def knot_index(cfg: DiffuserConfig) -> torch.Tensor:
    """The environment steps the U-Net's knots stand for: every ``stride``-th, the last at H-1."""
    idx = torch.arange(0, cfg.horizon, cfg.stride)
    return torch.cat([idx[:-1], torch.tensor([cfg.horizon - 1])]) if cfg.stride > 1 else idx


def velocity_scale(data, spec: WorldSpec, vel_dims: Sequence[int]) -> Optional[float]:
    """Least-squares c in vel_{t+1} ~ c * (pos_{t+1} - pos_t) over the source data (no actions):
    how a position-only demo gets the velocity channels ``vel_dims`` of its observations."""
    if not vel_dims:
        return None
    a, b = spec.skill_slice
    if len(vel_dims) != b - a:
        raise ValueError(f"diffuser.velocity_dims {list(vel_dims)}: one state dim per skill dim ({b - a}) is needed")
    v = np.flatnonzero(data.valid)
    dp = data.observations[v + 1, a:b] - data.observations[v, a:b]
    vel = data.observations[v + 1][:, list(vel_dims)]
    return float((vel * dp).sum() / max(1e-12, (dp * dp).sum()))


def demo_states(demo: np.ndarray, spec: WorldSpec, fill: np.ndarray, vel_dims: Sequence[int] = (),
                vel_scale: Optional[float] = None) -> np.ndarray:
    """(T, skill_dim) positions -> (T, state_dim) states: the positions, ``vel_dims`` from position
    differences (``vel_scale`` times), every other dim ``fill`` (the source data's mean)."""
    a, b = spec.skill_slice
    s = np.repeat(np.asarray(fill, dtype=np.float64)[None], len(demo), 0)
    s[:, a:b] = demo
    if vel_dims:
        d = np.diff(demo, axis=0, prepend=demo[:1])
        s[:, list(vel_dims)] = vel_scale * d
    return s
