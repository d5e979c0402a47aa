"""The point-mass environment: a point in [0, 1]^2 moved by ``STEP * action`` per step. Source is
open; in ``Wall`` the strip 0.45 <= x <= 0.55 below y = 0.7 is a wall (a move into it is refused)."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mstt_pointmass.spec import SPEC, STEP, START


def blocked(variant: str, p: np.ndarray) -> bool:
    return variant == "Wall" and 0.45 <= p[0] <= 0.55 and p[1] < 0.7


class PointMassEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, variant: str = "Source"):
        if variant not in ("Source",) + SPEC.targets:
            raise ValueError(f"unknown pointmass variant {variant!r}")
        self.variant = variant
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        box = spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.observation_space = spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})
        self.p = np.array(START, dtype=np.float64)

    def _obs(self):
        return {"observation": self.p.copy(), "achieved_goal": self.p.copy(),
                "desired_goal": np.asarray(SPEC.goal, dtype=np.float64)}

    def _info(self):
        return {"success": bool(np.linalg.norm(self.p - SPEC.goal) <= SPEC.goal_radius)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.p = np.asarray(START, dtype=np.float64) + self.np_random.uniform(-0.02, 0.02, 2)
        return self._obs(), self._info()

    def step(self, action):
        nxt = np.clip(self.p + STEP * np.clip(np.asarray(action, dtype=np.float64), -1, 1), 0.0, 1.0)
        if not blocked(self.variant, nxt):
            self.p = nxt
        info = self._info()
        return self._obs(), float(info["success"]), False, False, info
