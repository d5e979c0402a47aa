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
- a goal          (goal_dim,)   in the world's goal coordinates: ``state[goal_slice]`` within
                  ``goal_radius`` of it is "at the goal"; valid goals lie in ``goal_bounds``
                  (the world's sampler of valid goals is ``World.sample_goals``)
"""
from __future__ import annotations

from dataclasses import dataclass, field, asdict
from typing import Tuple


def within_bounds(point, low, high) -> bool:
    """``low <= point <= high`` element-wise, compared in float32, the wire's dtype: a goal on a bound
    (FetchReach's task goal y = 1.1) that arrives as float32 (1.10000002) is on it, not outside."""
    import numpy as np

    p, lo, hi = (np.asarray(v, dtype=np.float64).astype(np.float32) for v in (point, low, high))
    return bool(np.all(p >= lo) and np.all(p <= hi))


@dataclass(frozen=True)
class WorldSpec:
    name: str
    state_dim: int
    action_dim: int
    skill_slice: Tuple[int, int]          # [start, stop) of the state used for skills and demos
    horizon: int                          # H: steps per option
    goal: Tuple[float, ...]               # the task's goal, in goal coordinates (below)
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
    # The goal's coordinates: the state entries [start, stop) a goal is given in (empty = the skill
    # slice), and the box valid goals lie in (empty = the demo bounds). ``goal`` is the task's default.
    goal_slice: Tuple[int, ...] = field(default_factory=tuple)
    goal_low: Tuple[float, ...] = field(default_factory=tuple)
    goal_high: Tuple[float, ...] = field(default_factory=tuple)

    @property
    def skill_dim(self) -> int:
        return self.skill_slice[1] - self.skill_slice[0]

    def skill_part(self, state):
        """The observation-only part of a state (works on numpy arrays and torch tensors, any batch shape)."""
        return state[..., self.skill_slice[0]:self.skill_slice[1]]

    @property
    def goal_dims(self) -> Tuple[int, int]:
        """[start, stop) of the state a goal is given in."""
        return tuple(self.goal_slice) if self.goal_slice else tuple(self.skill_slice)

    @property
    def goal_dim(self) -> int:
        a, b = self.goal_dims
        return b - a

    @property
    def goal_bounds(self) -> Tuple[Tuple[float, ...], Tuple[float, ...]]:
        """(low, high): the box every valid goal lies in."""
        return (tuple(self.goal_low) or tuple(self.bounds_low)), (tuple(self.goal_high) or tuple(self.bounds_high))

    @property
    def reward_values(self) -> Tuple[float, float]:
        """(reward at the goal, reward elsewhere) of ``reward_kind``."""
        if self.reward_kind == "inside_goal":
            return 1.0, 0.0
        if self.reward_kind == "minus_one_until_goal":
            return 0.0, -1.0
        raise ValueError(f"unknown reward_kind {self.reward_kind!r}")

    def reward(self, goal_obs, goal=None):
        """Per-step reward from the goal coordinates of states (``state[goal_dims]``, ..., goal_dim; the
        skill part in every world here) for ``goal`` (default: the task's; any shape that broadcasts)."""
        import numpy as np

        g = np.asarray(self.goal if goal is None else goal, dtype=np.float64)
        d = np.linalg.norm(np.asarray(goal_obs, dtype=np.float64) - g, axis=-1)
        at_goal, elsewhere = self.reward_values
        return np.where(d <= self.goal_radius, at_goal, elsewhere).astype(np.float64)

    def check_goal(self, goal):
        """``goal`` as a float array of ``goal_dim`` inside ``goal_bounds``; ``ValueError`` (one line) if not."""
        import numpy as np

        g = np.asarray(goal, dtype=np.float64)
        if g.shape != (self.goal_dim,):
            raise ValueError(f"a {self.name} goal has {self.goal_dim} coordinates "
                             f"(state[{self.goal_dims[0]}:{self.goal_dims[1]}]), got shape {tuple(g.shape)}")
        if not np.isfinite(g).all():
            raise ValueError(f"the goal {g.tolist()} is not finite")
        low, high = self.goal_bounds
        if not within_bounds(g, low, high):
            raise ValueError(f"the goal {np.round(g, 4).tolist()} lies outside the {self.name} goal bounds "
                             f"{[float(v) for v in low]} .. {[float(v) for v in high]}")
        return g

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> "WorldSpec":
        kw = {}
        for k, v in d.items():
            kw[k] = tuple(v) if isinstance(v, list) else v
        return cls(**kw)
