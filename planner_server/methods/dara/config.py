"""DARA's configuration (``--set dara.FIELD=VALUE``)."""
from __future__ import annotations

from dataclasses import dataclass

from planner_server.components.config import Config, check


@dataclass
class DARAConfig(Config):
    SECTION = "dara"

    hidden: int = 256
    depth: int = 2
    classifier_steps: int = 2000
    classifier_noise: float = 0.1
    eta: float = 0.1
    clip: float = 10.0
    steps: int = 10000
    batch: int = 256
    lr: float = 3e-4
    gamma: float = 0.99
    expectile: float = 0.7
    temperature: float = 3.0
    tau: float = 0.005
    max_weight: float = 100.0
    # training speed: the dtype of the MLPs' matrix products (float32 | bfloat16 | auto = bfloat16
    # where the CPU runs it fast; CPU autocast, every network output, loss and target is float32)
    # and torch's fused CPU Adam
    train_dtype: str = "float32"
    fused_adam: bool = False

    @classmethod
    def tiny(cls) -> "DARAConfig":
        return cls(hidden=32, classifier_steps=20, steps=30, batch=32)

    def validate(self) -> "DARAConfig":
        check(self.hidden >= 1 and self.depth >= 1 and self.batch >= 2, "dara.hidden, dara.depth >= 1, dara.batch >= 2")
        check(0 < self.gamma < 1 and 0 < self.expectile < 1 and 0 < self.tau <= 1,
              "dara.gamma and dara.expectile in (0, 1), dara.tau in (0, 1]")
        check(self.clip > 0, "dara.clip must be > 0")
        return self
