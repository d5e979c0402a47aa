"""BC's policy and its hindsight goal sampler. Pure computation, no I/O.

The policy is ``a = tanh(MLP(norm(s), norm(g)))``. The source data's controller drove toward goals
it does not record, so goals are relabelled in hindsight: for a step ``t`` the goal is the skill
part of a state reached ``k`` steps later in the same contiguous stretch, ``k`` uniform in
``[1, goal_horizon]``.
"""
from __future__ import annotations

import numpy as np
import torch

from planner_server.components.nn import relu_mlp
from planner_server.methods.bc.config import BCConfig
from shared.specs import WorldSpec


class GoalPolicy(torch.nn.Module):
    """Input: the normalized state, the normalized goal and (with ``relative_goal``) the goal minus
    the state's skill part, in the goal normalizer's units."""

    def __init__(self, spec: WorldSpec, cfg: BCConfig):
        super().__init__()
        self.relative = cfg.relative_goal
        self.skill = spec.skill_slice
        extra = spec.skill_dim if cfg.relative_goal else 0
        self.net = relu_mlp(spec.state_dim + spec.skill_dim + extra, cfg.hidden, cfg.depth, spec.action_dim)

    def forward(self, s_n: torch.Tensor, g_n: torch.Tensor, rel: torch.Tensor = None) -> torch.Tensor:
        parts = [s_n, g_n] + ([rel] if self.relative else [])
        return torch.tanh(self.net(torch.cat(parts, -1)))


def run_ends(valid: np.ndarray) -> np.ndarray:
    """For each step t, the observation index that ends its contiguous valid stretch."""
    n = len(valid)
    end = np.empty(n, dtype=np.int64)
    nxt = n
    for t in range(n - 1, -1, -1):
        if not valid[t]:
            nxt = t
        end[t] = nxt
    return end


class GoalSampler:
    """Hindsight goals: (t, goal index) pairs from a dataset's valid steps."""

    def __init__(self, data, horizon: int, seed: int):
        self.obs = torch.from_numpy(data.observations).float()
        self.act = torch.from_numpy(data.actions).float()
        self.steps = np.flatnonzero(data.valid)
        if len(self.steps) == 0:
            raise ValueError("the dataset holds no valid steps")
        self.end = run_ends(data.valid)
        self.horizon = horizon
        self.rng = np.random.default_rng(seed)

    def batch(self, n: int):
        t = self.steps[self.rng.integers(len(self.steps), size=n)]
        room = self.end[t] - t                  # obs indices t+1 .. end[t] exist in this stretch
        k = 1 + (self.rng.random(n) * np.minimum(room, self.horizon)).astype(np.int64)
        return torch.from_numpy(t), torch.from_numpy(t + k)
