"""MSTT on pixels (the VisualNav world): a CNN frame encoder, the skill tokenizer over H-frame
windows of its latents, a retrieval option generator and the masked critic on the option graph.
See ``train.py`` (pipeline), ``planner.py`` (the planner contract) and ``cli.py`` (``python -m
planner_server.methods.mstt_visual``)."""
from __future__ import annotations

from planner_server.methods.base import Method


def _train(args, spec, data):
    from planner_server.methods.mstt_visual.cli import train_from_data

    return train_from_data(args, spec, data)


def _load(path, plan_overrides=None):
    from planner_server.methods.mstt_visual.planner import load

    return load(path, plan_overrides)


def _add_arguments(p) -> None:
    from planner_server.methods.mstt_visual.cli import add_train_arguments

    add_train_arguments(p)


METHOD = Method(name="mstt_visual", train=_train, load=_load, needs_mask=True,
                description="MSTT on image observations: CNN latents, VQ skill tokens on 8-frame windows, "
                            "retrieval option generator, exact masked critic on the option graph",
                add_arguments=_add_arguments)
