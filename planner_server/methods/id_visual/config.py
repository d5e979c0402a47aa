"""The ID baseline's configuration (``--set encoder.FIELD=V``, test time ``--set plan.FIELD=V``)."""
from __future__ import annotations

from dataclasses import dataclass, field

from planner_server.components.config import Config, check
from planner_server.components.frames import EncoderConfig


@dataclass
class IDPlanConfig(Config):
    lookahead: int = 1            # the demo frame this many after the nearest one is the target
    temperature: float = 0.0      # 0: the inverse model's argmax; > 0: sample its softmax (by the request seed)

    def validate(self) -> "IDPlanConfig":
        check(self.lookahead >= 0, "plan.lookahead must be >= 0")
        check(self.temperature >= 0, "plan.temperature must be >= 0")
        return self


@dataclass
class IDConfig(Config):
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    plan: IDPlanConfig = field(default_factory=IDPlanConfig)

    @classmethod
    def tiny(cls) -> "IDConfig":
        return cls(encoder=EncoderConfig(steps=60, batch=32))
