"""DARA (Liu et al. 2022): dynamics-aware reward augmentation of the source data from two domain
classifiers, then offline RL (IQL) on source + action-labelled target data. ``config.py``,
``model.py`` (classifiers, reward correction), ``train.py``, ``planner.py``."""
from planner_server.methods.base import Method, TrainRecipe


def _train(args, spec, data, world_preset=None):
    from planner_server.methods.dara.train import train_dara

    return train_dara(args, spec, data, world_preset)


def _load(path, plan_overrides=None, device: str = "cpu"):
    from planner_server.methods.dara.planner import load

    return load(path, plan_overrides)


def _config(args, spec, world_preset=None) -> dict:
    from planner_server.components.config import resolve
    from planner_server.methods.dara.config import DARAConfig

    return {"dara": resolve(DARAConfig, args, world_preset).to_dict()}


def _flags(p) -> None:
    from planner_server.components.training import add_baseline_arguments

    add_baseline_arguments(p, "--target-data", "--target")


METHOD = Method(name="dara", train=_train, load=_load, needs_mask=False, add_arguments=_flags, config=_config,
                recipe=TrainRecipe(per_target=True, target_data=True),
                description="DARA reward augmentation (two classifiers, eta 0.1, clip 10) + IQL (expectile 0.7, "
                            "temperature 3)")
