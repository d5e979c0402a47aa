"""Diffuser (Janner et al. 2022) on pixels, the Diffuser and Diffuser_t rows of Table 3 (VisualNav).

The diffusion runs over windows of [one-hot action channels, frame latents]: the frames are encoded
by ``mstt_visual``'s CNN frame encoder (trained here, or reused from an artifact folder with
``--encoder DIR``), the temporal U-Net and DDPM sampler are the state Diffuser's
(``planner_server/methods/diffuser/model.py``). The current frame's latent is inpainted at the first
step and the demo's last frame's latent (the goal) at the last; the planned actions (argmax of the
action channels) are executed open loop. ``diffuser_t_visual`` is the same fine-tuned on the target's
one observation-only image demo (latent channels only). See ``train.py``.
"""
from __future__ import annotations

from planner_server.methods.base import Method


def _add_arguments(p) -> None:
    from planner_server.methods.bc.train import add_arguments

    add_arguments(p)
    names = {a for act in p._actions for a in act.option_strings}
    if "--encoder" not in names:
        p.add_argument("--encoder", help="diffuser_visual: reuse the frame encoder of this artifact folder "
                                         "(mstt_visual, id_visual or diffuser_visual) instead of training one")


def _train(args, spec, data, world_preset=None):
    from planner_server.methods.diffuser_visual.train import train_diffuser_visual

    return train_diffuser_visual(args, spec, data, world_preset)


def _train_t(args, spec, data, world_preset=None):
    from planner_server.methods.diffuser_visual.train import train_diffuser_t_visual

    return train_diffuser_t_visual(args, spec, data, world_preset)


def _loader(method: str):
    def load(path, plan_overrides=None, device: str = "cpu"):
        from planner_server.methods.diffuser_visual.train import load as _load

        if device != "cpu":
            raise ValueError(f"{method} plans on the CPU")
        return _load(path, method, plan_overrides)

    return load


DIFFUSER_VISUAL = Method(
    name="diffuser_visual", train=_train, load=_loader("diffuser_visual"), needs_mask=False,
    description="Diffuser on frame latents: temporal U-Net over [one-hot actions, CNN latents], current frame "
                "and the demo's last frame inpainted, planned actions executed open loop",
    add_arguments=_add_arguments)
DIFFUSER_T_VISUAL = Method(
    name="diffuser_t_visual", train=_train_t, load=_loader("diffuser_t_visual"), needs_mask=False,
    description="diffuser_visual fine-tuned on the target's observation-only image demo (latent channels)",
    add_arguments=_add_arguments)
