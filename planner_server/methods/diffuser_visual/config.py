"""Diffuser on pixels: its configuration (``--set diffuser.FIELD=V``, ``--set encoder.FIELD=V``)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Tuple

from planner_server.components.config import Config, check
from planner_server.components.frames import EncoderConfig

PLAN_FIELDS = ("sample_steps", "replan_every", "actions")     # the test-time settings (plan.FIELD)
ACTION_SOURCES = ("channels", "inverse")


@dataclass
class VisualDiffuserConfig(Config):
    SECTION = "diffuser"

    horizon: int = 64           # steps from the current frame (step 0) to the goal frame (step H-1)
    dim: int = 32
    dim_mults: Tuple[int, ...] = (1, 2, 4)
    n_diffusion: int = 64
    steps: int = 6000
    batch: int = 32
    lr: float = 5e-4
    action_weight: float = 1.0  # loss weight of the action channels (1 = the original's uniform x0 loss)
    ema_decay: float = 0.999
    ema_start: int = 500
    sample_steps: int = 0       # 0 = all n_diffusion steps at planning time
    replan_every: int = 0       # 0 = execute the whole plan open loop, then plan again
    # which actions a plan executes: "channels" = the argmax of its action channels; "inverse" = the
    # frame encoder's inverse-dynamics head on consecutive planned latents (the plan's latents followed,
    # as the state Diffuser's tracker follows its planned states; the last step from the channels)
    actions: str = "channels"
    finetune_steps: int = 600   # diffuser_t_visual
    finetune_lr: float = 1e-4

    @classmethod
    def tiny(cls) -> "VisualDiffuserConfig":
        return cls(horizon=8, dim=8, dim_mults=(1, 2), n_diffusion=4, steps=4, batch=4, ema_start=0, finetune_steps=3)

    def validate(self) -> "VisualDiffuserConfig":
        self.dim_mults = tuple(int(m) for m in self.dim_mults)
        check(self.actions in ACTION_SOURCES,
              f"plan.actions must be one of {', '.join(ACTION_SOURCES)}, got {self.actions!r}")
        check(self.horizon >= 2 and self.n_diffusion >= 1, "diffuser.horizon >= 2 and diffuser.n_diffusion >= 1")
        return self


@dataclass
class DiffuserVisualConfig(Config):
    """The whole configuration: the diffusion (``diffuser.FIELD``) and the frame encoder (``encoder.FIELD``)."""

    diffuser: VisualDiffuserConfig = field(default_factory=VisualDiffuserConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)

    @classmethod
    def tiny(cls) -> "DiffuserVisualConfig":
        return cls(diffuser=VisualDiffuserConfig.tiny(), encoder=EncoderConfig(steps=10, batch=16))
