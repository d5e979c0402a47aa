"""MSTT on pixels (the VisualNav world): a CNN frame encoder, the skill tokenizer over H-frame
windows of its latents, a retrieval option generator and the masked critic on the option graph.
``config.py``, ``model.py`` (option tables, the exact masked critic), ``train.py`` (the pipeline),
``planner.py`` (the planner contract); trained by ``mstt-train --method mstt_visual``."""
from __future__ import annotations

from planner_server.methods.base import Method


def _train(args, spec, data, world_preset=None):
    from planner_server.methods.mstt_visual.train import train

    return train(args, spec, data, world_preset)


def _load(path, plan_overrides=None, device: str = "cpu"):
    from planner_server.methods.mstt_visual.planner import load

    if device != "cpu":
        raise ValueError("mstt_visual plans on the CPU (a decision takes about a millisecond)")
    return load(path, plan_overrides)


def _config(args, spec, world_preset=None) -> dict:
    from planner_server.methods.mstt_visual.train import make_config

    return make_config(args, spec, world_preset).to_dict()


METHOD = Method(name="mstt_visual", train=_train, load=_load, needs_mask=True, config=_config,
                description="MSTT on image observations: CNN latents, VQ skill tokens on 8-frame windows, "
                            "retrieval option generator, exact masked critic on the option graph")
