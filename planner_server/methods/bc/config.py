"""BC's configuration (``--set bc.FIELD=VALUE``)."""
from __future__ import annotations

from dataclasses import dataclass

from planner_server.components.config import Config, check


@dataclass
class BCConfig(Config):
    SECTION = "bc"

    hidden: int = 256
    depth: int = 3
    steps: int = 10000
    batch: int = 256
    lr: float = 1e-3
    goal_horizon: int = 256       # hindsight goals up to this many steps ahead
    relative_goal: bool = True    # also feed goal - position (the sanity row needs it, see docs/baselines.md)
    finetune_steps: int = 3000    # bc_ta: steps on the target data
    finetune_lr: float = 3e-4

    @classmethod
    def tiny(cls) -> "BCConfig":
        return cls(hidden=32, depth=2, steps=60, batch=64, goal_horizon=32, finetune_steps=30)

    def validate(self) -> "BCConfig":
        check(self.hidden >= 1 and self.depth >= 1, "bc.hidden and bc.depth must be >= 1")
        check(self.steps >= 0 and self.batch >= 1 and self.finetune_steps >= 0,
              "bc.steps, bc.finetune_steps >= 0 and bc.batch >= 1")
        check(self.goal_horizon >= 1, "bc.goal_horizon must be >= 1")
        return self
