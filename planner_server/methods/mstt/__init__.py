"""MSTT (the paper's method): skill tokenizer, option diffuser, mask-conditioned critic, Algorithm 2.
``config.py`` (validated dataclasses, ``preset``), ``models/`` (the option diffuser and the masked
critic, no I/O; the tokenizer is ``planner_server/components/tokenizer.py``), ``train/`` (one loop per
component, ``pipeline.py``), ``planner.py`` (mask inference, batched Algorithm 2), ``progress.py``
(the demo-progress term)."""
from __future__ import annotations

from planner_server.methods.base import Method, TrainRecipe


def _train(args, spec, data, world_preset=None):
    from planner_server.methods.mstt.train.pipeline import train

    return train(args, spec, data, world_preset)


def _load(path, plan_overrides=None, device: str = "cpu"):
    from planner_server.methods.mstt.planner import load_planner

    return load_planner(path, plan_overrides=plan_overrides, device=device)


def _add_arguments(p):
    from planner_server.methods.mstt.train.pipeline import add_arguments

    add_arguments(p)


def _config(args, spec, world_preset=None) -> dict:
    from planner_server.methods.mstt.train.pipeline import make_config

    return make_config(args, spec, world_preset).to_dict()


METHOD = Method(name="mstt", train=_train, load=_load, needs_mask=True, add_arguments=_add_arguments,
                train_devices=("cpu", "cuda"), config=_config, recipe=TrainRecipe(),
                description="Masked Skill Token Training: tokens seen in the demo form the mask; the best "
                            "feasible option by the mask-conditioned critic is executed.")
