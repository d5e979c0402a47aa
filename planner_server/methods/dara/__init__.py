"""DARA (Liu et al. 2022): dynamics-aware reward augmentation of the source data from two domain
classifiers, then offline RL (IQL) on source + action-labelled target data. See ``train.py``."""
from planner_server.methods.base import Method, TrainRecipe
from planner_server.methods.bc.train import add_arguments
from planner_server.methods.dara.train import load, train_dara

DARA = Method(name="dara", train=train_dara, load=lambda path, plan_overrides=None, device="cpu": load(path), needs_mask=False,
              description="DARA reward augmentation (two classifiers, eta 0.1, clip 10) + IQL (expectile 0.7, temperature 3)",
              add_arguments=add_arguments, recipe=TrainRecipe(per_target=True, target_data=True))
