"""Behaviour cloning baselines: ``bc`` (source data only) and ``bc_ta`` (BC fine-tuned on
action-labelled target demonstrations). ``config.py`` (BCConfig), ``model.py`` (the goal policy,
hindsight goals), ``train.py`` (both trainings), ``planner.py`` (loading)."""
from planner_server.methods.base import Method, TrainRecipe


def _train_bc(args, spec, data, world_preset=None):
    from planner_server.methods.bc.train import train_bc

    return train_bc(args, spec, data, world_preset)


def _train_bc_ta(args, spec, data, world_preset=None):
    from planner_server.methods.bc.train import train_bc_ta

    return train_bc_ta(args, spec, data, world_preset)


def _loader(method: str):
    def load(path, plan_overrides=None, device: str = "cpu"):
        from planner_server.methods.bc.planner import load as _load

        return _load(path, method, plan_overrides)

    return load


def _config(args, spec, world_preset=None) -> dict:
    from planner_server.components.config import resolve
    from planner_server.methods.bc.config import BCConfig

    return {"bc": resolve(BCConfig, args, world_preset).to_dict()}


def _flags(p) -> None:
    from planner_server.components.training import add_baseline_arguments

    add_baseline_arguments(p, "--target-data", "--init", "--target")


METHOD = Method(name="bc", train=_train_bc, load=_loader("bc"), needs_mask=False, add_arguments=_flags,
                config=_config, recipe=TrainRecipe(),
                description="goal-conditioned behaviour cloning on the source data (hindsight goals; the task "
                            "goal at test time)")
BC_TA = Method(name="bc_ta", train=_train_bc_ta, load=_loader("bc_ta"), needs_mask=False, add_arguments=_flags,
               config=_config, description="BC fine-tuned on action-labelled target demonstrations",
               recipe=TrainRecipe(per_target=True, target_data=True, init="bc"))
