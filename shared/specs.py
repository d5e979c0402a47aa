"""World specs: the plain facts about a world that both the planner and the simulator need.

The planner learns from a spec plus a dataset; it never imports a simulator. Each world defines its
spec in its own folder (``sim_client/worlds/<name>/spec.py``); the spec travels with the dataset
(``mstt_dataset.json``) and with every artifact folder (``config.json``).

Shapes used everywhere (the "data interface" between task code and method code):

- ``state``       (state_dim,)  the full observation the diffuser and critic condition on
- ``skill obs``   (skill_dim,)  ``state[skill_slice]``: the observation-only part skills and demos use
- ``action``      (action_dim,) in [-1, 1]
- an option       H steps: observations (H, state_dim), actions (H, action_dim)
- a demo          (T, skill_dim), T >= 2 (resampled by arc length before use)
"""
from __future__ import annotations

from dataclasses import dataclass, field, asdict
from typing import Tuple


@dataclass(frozen=True)
class WorldSpec:
    name: str
    state_dim: int
    action_dim: int
    skill_slice: Tuple[int, int]          # [start, stop) of the state used for skills and demos
    horizon: int                          # H: steps per option
    goal: Tuple[float, ...]               # in skill coordinates
    goal_radius: float
    episode_len: int
    reward_kind: str                      # "inside_goal" (1 within radius, else 0) or "minus_one_until_goal"
    bounds_low: Tuple[float, ...]         # skill-space box demos must lie in
    bounds_high: Tuple[float, ...]
    max_step: float                       # physical max displacement per step (skill units)
    gamma: float = 0.99
    targets: Tuple[str, ...] = field(default_factory=tuple)
    # image worlds: a state is a frame of this shape (uint8 pixels), flattened to state_dim
    obs_shape: Tuple[int, ...] = field(default_factory=tuple)
    # discrete actions: an action row is a one-hot vector over action_dim choices (argmax is applied)
    discrete_actions: bool = False

    @property
    def skill_dim(self) -> int:
        return self.skill_slice[1] - self.skill_slice[0]

    def skill_part(self, state):
        """The observation-only part of a state (works on numpy arrays and torch tensors, any batch shape)."""
        return state[..., self.skill_slice[0]:self.skill_slice[1]]

    def reward(self, skill_obs):
        """Per-step reward from skill observations (..., skill_dim) -> (...)."""
        import numpy as np

        d = np.linalg.norm(np.asarray(skill_obs, dtype=np.float64) - np.asarray(self.goal), axis=-1)
        if self.reward_kind == "inside_goal":
            return (d <= self.goal_radius).astype(np.float64)
        if self.reward_kind == "minus_one_until_goal":
            return np.where(d <= self.goal_radius, 0.0, -1.0)
        raise ValueError(f"unknown reward_kind {self.reward_kind!r}")

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> "WorldSpec":
        kw = {}
        for k, v in d.items():
            kw[k] = tuple(v) if isinstance(v, list) else v
        return cls(**kw)
