"""Diffuser's configuration (``--set diffuser.FIELD=VALUE``).

Departures from the original, for 2 CPU cores (all here): 64 diffusion steps for training and
sampling (the original Maze2D configs: 256); the U-Net sees the plan at a ``stride`` of environment
steps and the planner interpolates the knots linearly back to every step for the tracking
controller; a smaller U-Net (dim 32, mults 1-2-4).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import List, Tuple

from planner_server.components.config import Config, check
from planner_server.components.training import train_dtype

LR_SCHEDULES = ("constant", "cosine")


@dataclass
class DiffuserConfig(Config):
    SECTION = "diffuser"

    horizon: int = 256          # environment steps from the start state to the inpainted goal state
    stride: int = 8             # environment steps between two knots the U-Net sees
    dim: int = 32
    dim_mults: Tuple[int, ...] = (1, 2, 4)
    n_diffusion: int = 64
    steps: int = 10000
    batch: int = 32
    lr: float = 5e-4
    action_weight: float = 1.0  # loss weight of the action channels (1 = the original's uniform x0 loss)
    ema_decay: float = 0.999    # the planner samples with an exponential moving average of the weights
    ema_start: int = 500        # EMA = the weights until this step, then updated every step
    sample_steps: int = 0       # 0 = all n_diffusion steps at planning time
    # training speed: the dtype of the step's convolutions and matrix products (float32 | bfloat16 |
    # auto = bfloat16 where the CPU runs it fast; CPU autocast, the weights, Adam and the average
    # stay float32), torch's fused CPU Adam, and the learning rate over the run (constant | cosine:
    # from lr down to 0 at the last step)
    train_dtype: str = "float32"
    fused_adam: bool = False
    lr_schedule: str = "constant"
    # the tracking controller: keyword arguments of the world's tracker (JSON), sent as
    # info()["tracking"]; each world's preset gives Diffuser's controller in its tracker's terms
    tracking: str = "{}"
    # the state dims that are the time derivatives of the skill positions (one per skill dim, in
    # order): diffuser_t fills them from the demo's position differences; [] = not derivable, those
    # channels are left out of the fine-tuning loss like every other non-position channel
    velocity_dims: List[int] = dataclasses.field(default_factory=list)
    # diffuser_t: fine-tuning on the demo (observation channels only)
    finetune_steps: int = 600
    finetune_lr: float = 1e-4

    @classmethod
    def tiny(cls) -> "DiffuserConfig":
        return cls(horizon=16, stride=2, dim=8, dim_mults=(1, 2), n_diffusion=4, steps=4, batch=4, finetune_steps=3)

    @property
    def knots(self) -> int:
        return self.horizon // self.stride

    def validate(self) -> "DiffuserConfig":
        self.dim_mults = tuple(int(m) for m in self.dim_mults)
        tracking_kwargs(self)
        check(self.lr_schedule in LR_SCHEDULES,
              f"diffuser.lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got {self.lr_schedule!r}")
        train_dtype(self.train_dtype, "diffuser.train_dtype")
        check(self.horizon % self.stride == 0, f"horizon {self.horizon} must be a multiple of stride {self.stride}")
        return self


def tracking_kwargs(cfg: DiffuserConfig) -> dict:
    try:
        kw = json.loads(cfg.tracking or "{}")
    except ValueError:
        kw = None
    if not isinstance(kw, dict):
        raise ValueError(f"diffuser.tracking must be a JSON object of tracker keyword arguments, got {cfg.tracking!r}")
    return kw
