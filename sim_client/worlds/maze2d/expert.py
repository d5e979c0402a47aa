"""A scripted expert in the Maze2D target worlds: action-labelled target data for the baselines
that the paper gives more target information than MSTT (BC_ta, DARA).

The expert knows the target's open route: the waypoint PD controller (D4RL's gains, 10 and -1)
through the route's cell centres from the reset position (start cell ± 0.25), then holds the goal
centre until the episode ends (350 steps), with Gaussian action noise (sigma 0.1) so the data is
not one line. Each episode is one Minari episode; rewards are the world's (1 inside the goal).
"""
from __future__ import annotations

from typing import Dict, List

import numpy as np

from sim_client.worlds.maze2d.spec import SPEC as MAZE2D


def expert_episodes(variant: str, episodes: int, seed: int = 0, action_noise: float = 0.1,
                    progress: bool = True) -> List[Dict[str, np.ndarray]]:
    from tqdm import tqdm

    from sim_client.controllers import WaypointFollower, pd_action
    from sim_client.worlds.maze2d.env import OPEN_ROUTE, Maze2DEnv, route_waypoints

    if variant not in OPEN_ROUTE:
        raise ValueError(f"no Maze2D expert for {variant!r}; choose one of {', '.join(OPEN_ROUTE)}")
    rng = np.random.default_rng(seed)
    env = Maze2DEnv(variant)
    out = []
    for i in tqdm(range(episodes), desc=f"expert maze2d {variant}", disable=not progress):
        obs, _ = env.reset(seed=seed * 100_000 + i)
        follow = WaypointFollower(route_waypoints(OPEN_ROUTE[variant]), switch_radius=0.2)
        states, actions, rewards = [obs["observation"].copy()], [], []
        for _ in range(MAZE2D.episode_len):
            o = obs["observation"]
            a = follow(o[:2], o[2:]) if not follow.done else pd_action(o[:2], o[2:], MAZE2D.goal)
            a = np.clip(a + rng.normal(0.0, action_noise, 2), -1.0, 1.0)
            obs, r, *_ = env.step(a)
            states.append(obs["observation"].copy())
            actions.append(a)
            rewards.append(r)
        out.append({"observations": np.asarray(states), "actions": np.asarray(actions),
                    "rewards": np.asarray(rewards, dtype=np.float64)})
    env.close()
    return out
