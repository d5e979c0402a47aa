"""Diffuser on pixels: the temporal U-Net over [one-hot actions, frame latents]. Pure computation."""
from __future__ import annotations

from planner_server.components.unet import GaussianDiffusion, TemporalUnet
from planner_server.methods.diffuser_visual.config import VisualDiffuserConfig


def build(cfg: VisualDiffuserConfig, action_dim: int, latent_dim: int) -> GaussianDiffusion:
    net = TemporalUnet(cfg.horizon, action_dim + latent_dim, cfg.dim, cfg.dim_mults)
    return GaussianDiffusion(net, action_dim, cfg.n_diffusion)
