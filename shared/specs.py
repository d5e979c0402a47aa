"""World specs: the plain facts about a world that both the planner and the simulator need.

The planner learns from a spec plus a dataset; it never imports a simulator. Adding a world
means adding a spec here and a module under ``sim_client/worlds``.

Shapes used everywhere (the "data interface" between task code and method code):

- ``state``       (state_dim,)  the full observation the diffuser and critic condition on
- ``skill obs``   (skill_dim,)  ``state[skill_slice]``: the observation-only part skills and demos use
- ``action``      (action_dim,) in [-1, 1]
- an option       H steps: observations (H, state_dim), actions (H, action_dim)
- a demo          (T, skill_dim), T >= H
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


MAZE2D = WorldSpec(
    name="maze2d",
    state_dim=4,                 # x, y, vx, vy in the maze frame
    action_dim=2,
    skill_slice=(0, 2),          # x, y
    horizon=32,
    goal=(4.0, 4.0),
    goal_radius=0.5,
    episode_len=350,
    reward_kind="inside_goal",
    bounds_low=(0.5, 0.5),       # inside the outer walls (cell centres 1..5 x 1..4)
    bounds_high=(5.5, 4.5),
    max_step=0.05,
    gamma=0.99,
    targets=("T1", "T2", "T3"),
)

FETCH = WorldSpec(
    name="fetch",
    state_dim=10,                # FetchReach observation: grip_pos(3), finger pos(2), grip_velp(3), finger vel(2)
    action_dim=4,
    skill_slice=(0, 3),          # gripper x, y, z
    horizon=8,
    goal=(1.1, 1.1, 0.6),
    goal_radius=0.05,
    episode_len=50,
    reward_kind="minus_one_until_goal",
    bounds_low=(0.9, 0.3, 0.3),
    bounds_high=(1.6, 1.2, 0.7),
    max_step=0.03,
    gamma=0.99,
    targets=("Target",),
)

SPECS = {s.name: s for s in (MAZE2D, FETCH)}


def get_spec(name: str) -> WorldSpec:
    try:
        return SPECS[name]
    except KeyError:
        raise KeyError(f"unknown env {name!r}; known: {', '.join(sorted(SPECS))}") from None
