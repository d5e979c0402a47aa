"""Behaviour cloning baselines: ``bc`` (source data only) and ``bc_ta`` (BC fine-tuned on
action-labelled target demonstrations). See ``model.py`` for the policy and ``train.py`` for both."""
from planner_server.methods.base import Method, TrainRecipe
from planner_server.methods.bc.train import add_arguments, load, train_bc, train_bc_ta

BC = Method(name="bc", train=train_bc, load=lambda path, plan_overrides=None, device="cpu": load(path, "bc"), needs_mask=False,
            description="goal-conditioned behaviour cloning on the source data (hindsight goals; the task goal at test time)",
            add_arguments=add_arguments, recipe=TrainRecipe())
BC_TA = Method(name="bc_ta", train=train_bc_ta, load=lambda path, plan_overrides=None, device="cpu": load(path, "bc_ta"),
               needs_mask=False, description="BC fine-tuned on action-labelled target demonstrations",
               add_arguments=add_arguments, recipe=TrainRecipe(per_target=True, target_data=True, init="bc"))
