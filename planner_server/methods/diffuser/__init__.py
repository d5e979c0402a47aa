"""Diffuser (Janner et al. 2022) trained on the source data, and Diffuser_t: the same fine-tuned on
the target's single observation-only demonstration. ``config.py``, ``model.py`` (the network, knots,
demo states), ``train.py``, ``planner.py`` (the open-loop planner); the temporal U-Net and its
sampler are ``planner_server/components/unet.py``."""
from planner_server.methods.base import Method, TrainRecipe


def _train(args, spec, data, world_preset=None):
    from planner_server.methods.diffuser.train import train_diffuser

    return train_diffuser(args, spec, data, world_preset)


def _train_t(args, spec, data, world_preset=None):
    from planner_server.methods.diffuser.train import train_diffuser_t

    return train_diffuser_t(args, spec, data, world_preset)


def _loader(method: str):
    def load(path, plan_overrides=None, device: str = "cpu"):
        from planner_server.methods.diffuser.planner import load as _load

        return _load(path, method, plan_overrides)

    return load


def _config(args, spec, world_preset=None) -> dict:
    from planner_server.components.config import resolve
    from planner_server.methods.diffuser.config import DiffuserConfig

    return {"diffuser": resolve(DiffuserConfig, args, world_preset).to_dict()}


def _flags(p) -> None:
    from planner_server.components.training import add_baseline_arguments

    add_baseline_arguments(p, "--init", "--demo", "--target")


METHOD = Method(name="diffuser", train=_train, load=_loader("diffuser"), needs_mask=False, add_arguments=_flags,
                config=_config, recipe=TrainRecipe(), description="temporal U-Net over [actions, observations], start and goal "
                                            "inpainted, open-loop plan + tracking controller")
DIFFUSER_T = Method(name="diffuser_t", train=_train_t, load=_loader("diffuser_t"), needs_mask=False,
                    add_arguments=_flags, config=_config,
                    recipe=TrainRecipe(per_target=True, demo=True, init="diffuser"),
                    description="Diffuser fine-tuned on the target's observation-only demo (observation channels)")
