"""Diffuser (Janner et al. 2022) trained on the source data, and Diffuser_t: the same fine-tuned on
the target's single observation-only demonstration. See ``train.py``."""
from planner_server.methods.base import Method, TrainRecipe
from planner_server.methods.bc.train import add_arguments
from planner_server.methods.diffuser.train import load, train_diffuser, train_diffuser_t

DIFFUSER = Method(name="diffuser", train=train_diffuser, load=lambda path, plan_overrides=None, device="cpu": load(path, "diffuser", plan_overrides),
                  needs_mask=False, description="temporal U-Net over [actions, observations], start and goal inpainted, "
                  "open-loop plan + tracking controller", add_arguments=add_arguments,
                  recipe=TrainRecipe())
DIFFUSER_T = Method(name="diffuser_t", train=train_diffuser_t,
                    load=lambda path, plan_overrides=None, device="cpu": load(path, "diffuser_t", plan_overrides), needs_mask=False,
                    description="Diffuser fine-tuned on the target's observation-only demo (observation channels)",
                    add_arguments=add_arguments, recipe=TrainRecipe(per_target=True, demo=True, init="diffuser"))
