"""BC's planner: the goal-conditioned policy toward the task goal (``spec.goal``), one action per call."""
from __future__ import annotations

from pathlib import Path

import torch

from planner_server import artifacts as art
from planner_server.components.config import plan_overrides
from planner_server.components.normalize import Normalizer
from planner_server.components.reactive import ReactivePlanner
from planner_server.methods.bc.config import BCConfig
from planner_server.methods.bc.model import GoalPolicy
from shared.specs import WorldSpec


def load(path, method: str, overrides=None) -> ReactivePlanner:
    cfg, t, manifest = art.read_method_artifacts(path, method, ["policy"])
    spec = WorldSpec.from_dict(cfg["spec"])
    bcfg = plan_overrides(BCConfig.from_dict(cfg["bc"]), overrides, fields=())
    pt = t["policy"]
    policy = art.load_weights(GoalPolicy(spec, bcfg), pt, "model", path).eval()
    s_norm, g_norm = Normalizer.from_state(pt, "norm.state"), Normalizer.from_state(pt, "norm.goal")
    goal_raw = torch.tensor(spec.goal, dtype=torch.float32)[None]
    goal = g_norm(goal_raw)
    a, b = spec.skill_slice

    def act(states: torch.Tensor) -> torch.Tensor:
        return policy(s_norm(states), goal.expand(len(states), -1), (goal_raw - states[:, a:b]) / g_norm.std)

    return ReactivePlanner(spec, method, act, manifest_hash=art.manifest_hash(Path(path)), manifest=manifest,
                           path=Path(path), info_extra={"target": manifest.get("target")})
