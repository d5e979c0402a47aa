"""Low-level controllers shared by data collection, demos and option execution."""
from __future__ import annotations

import numpy as np

from sim_client.worlds.base import state_of


def pd_action(pos, vel, target, p_gain: float = 10.0, d_gain: float = -1.0) -> np.ndarray:
    """D4RL's waypoint PD law: ``p_gain * (target - pos) + d_gain * vel``, clipped to [-1, 1]."""
    a = p_gain * (np.asarray(target) - np.asarray(pos)) + d_gain * np.asarray(vel)
    return np.clip(a, -1.0, 1.0)


class WaypointFollower:
    """Drives through a list of waypoints with a PD law; advances when within ``switch_radius``."""

    def __init__(self, waypoints, switch_radius: float = 0.2, p_gain: float = 10.0, d_gain: float = -1.0):
        self.waypoints = np.asarray(waypoints, dtype=np.float64)
        self.i = 0
        self.switch_radius = switch_radius
        self.p_gain, self.d_gain = p_gain, d_gain

    @property
    def done(self) -> bool:
        return self.i >= len(self.waypoints)

    def target(self) -> np.ndarray:
        return self.waypoints[min(self.i, len(self.waypoints) - 1)]

    def __call__(self, pos, vel) -> np.ndarray:
        while self.i < len(self.waypoints) - 1 and np.linalg.norm(self.waypoints[self.i] - pos) < self.switch_radius:
            self.i += 1
        if self.i == len(self.waypoints) - 1 and np.linalg.norm(self.waypoints[-1] - pos) < self.switch_radius:
            self.i = len(self.waypoints)
        return pd_action(pos, vel, self.target(), self.p_gain, self.d_gain)


def scripted_episodes(env, make_policy, episodes: int, steps: int, seed: int = 0, action_noise: float = 0.1,
                      noise_dims: int = None, desc: str = "expert", progress: bool = True):
    """Roll a scripted policy out for ``episodes`` episodes of ``steps`` steps: action-labelled data.

    ``make_policy()`` gives a fresh policy per episode, ``obs dict -> action``; Gaussian noise
    (``action_noise``) is added to its first ``noise_dims`` entries (all when None), then the action
    is clipped to [-1, 1]. Episode ``i`` resets with seed ``seed * 100_000 + i``. Returns one dict
    per episode: ``observations`` (steps+1, S), ``actions`` (steps, A), ``rewards`` (steps,)."""
    from tqdm import tqdm

    rng = np.random.default_rng(seed)
    out = []
    for i in tqdm(range(episodes), desc=desc, disable=not progress):
        obs, _ = env.reset(seed=seed * 100_000 + i)
        policy = make_policy()
        states, actions, rewards = [np.array(state_of(obs))], [], []
        for _ in range(steps):
            a = np.array(policy(obs), dtype=np.float64)
            k = len(a) if noise_dims is None else noise_dims
            a[:k] += rng.normal(0.0, action_noise, k)
            a = np.clip(a, -1.0, 1.0)
            obs, r, *_ = env.step(a)
            states.append(np.array(state_of(obs)))
            actions.append(a)
            rewards.append(r)
        out.append({"observations": np.asarray(states), "actions": np.asarray(actions),
                    "rewards": np.asarray(rewards, dtype=np.float64)})
    return out
