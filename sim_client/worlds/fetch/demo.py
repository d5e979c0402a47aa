"""The built-in FetchReach demo: gripper positions along the safe route around the box."""
from __future__ import annotations

import numpy as np

from sim_client.worlds.fetch.control import RouteFollower
from sim_client.worlds.fetch.env import GOAL, SAFE_ROUTE, FetchReachBoxEnv, count_entries, in_box
from sim_client.worlds.fetch.spec import SPEC as FETCH


def fetch_demo(target: str = "Target", seed: int = 0, stop_radius: float = 0.02) -> np.ndarray:
    """One safe observation-only demo: gripper positions along ``SAFE_ROUTE`` (around the box's
    near side) from the reset position until within ``stop_radius`` of the goal, (T, 3)."""
    if target not in FETCH.targets:
        raise ValueError(f"unknown FetchReach target {target!r}; choose one of {', '.join(FETCH.targets)}")
    env = FetchReachBoxEnv(target)
    obs, _ = env.reset(seed=seed)
    follow = RouteFollower(SAFE_ROUTE)
    pts = [obs["achieved_goal"]]
    for _ in range(4 * FETCH.episode_len):
        obs, _, _, _, info = env.step(follow(obs["achieved_goal"]))
        pts.append(obs["achieved_goal"])
        if np.linalg.norm(obs["achieved_goal"] - GOAL) < stop_radius:
            break
    env.close()
    pts = np.asarray(pts)
    if count_entries(pts) or in_box(pts).any():
        raise RuntimeError("the built-in Fetch demo entered the box")  # guarded by the tests
    return pts
