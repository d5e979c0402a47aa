"""Diffuser (Janner et al. 2022) on pixels, the Diffuser and Diffuser_t rows of Table 3 (VisualNav).

The diffusion runs over windows of [one-hot action channels, frame latents]: the frames are encoded
by the pixel methods' frame encoder (``planner_server/components/frames.py``; trained here, or reused
from an artifact folder with ``--encoder DIR``), the temporal U-Net and DDPM sampler are the state
Diffuser's (``planner_server/components/unet.py``). The current frame's latent is inpainted at the
first step and the demo's last frame's latent (the goal) at the last; the planned actions (argmax
of the action channels) are executed open loop. ``diffuser_t_visual`` is the same fine-tuned on the
target's one observation-only image demo (latent channels only). ``config.py``, ``model.py``,
``train.py``, ``planner.py``.
"""
from __future__ import annotations

from planner_server.methods.base import Method


def _flags(p) -> None:
    from planner_server.components.training import add_baseline_arguments

    add_baseline_arguments(p, "--init", "--demo", "--target", "--encoder")


def _train(args, spec, data, world_preset=None):
    from planner_server.methods.diffuser_visual.train import train_diffuser_visual

    return train_diffuser_visual(args, spec, data, world_preset)


def _train_t(args, spec, data, world_preset=None):
    from planner_server.methods.diffuser_visual.train import train_diffuser_t_visual

    return train_diffuser_t_visual(args, spec, data, world_preset)


def _loader(method: str):
    def load(path, plan_overrides=None, device: str = "cpu"):
        from planner_server.methods.diffuser_visual.planner import load as _load

        if device != "cpu":
            raise ValueError(f"{method} plans on the CPU")
        return _load(path, method, plan_overrides)

    return load


def _config(args, spec, world_preset=None) -> dict:
    from planner_server.components.config import resolve
    from planner_server.methods.diffuser_visual.config import DiffuserVisualConfig

    return resolve(DiffuserVisualConfig, args, world_preset).to_dict()


METHOD = Method(
    name="diffuser_visual", train=_train, load=_loader("diffuser_visual"), needs_mask=False, config=_config,
    description="Diffuser on frame latents: temporal U-Net over [one-hot actions, CNN latents], current frame "
                "and the demo's last frame inpainted, planned actions executed open loop",
    add_arguments=_flags)
DIFFUSER_T_VISUAL = Method(
    name="diffuser_t_visual", train=_train_t, load=_loader("diffuser_t_visual"), needs_mask=False, config=_config,
    description="diffuser_visual fine-tuned on the target's observation-only image demo (latent channels)",
    add_arguments=_flags)
