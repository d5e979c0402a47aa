"""A maze world's built-in demo: the BFS/waypoint controller from the start along a variant's
shortest route to the goal (observation-only positions)."""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from sim_client.worlds.maze.layout import MazeLayout


def route_demo(layout: MazeLayout, variant: str, seed: int = 0, goal: Optional[Sequence[float]] = None,
               start: Optional[Sequence[float]] = None, max_steps: int = 1000) -> np.ndarray:
    """Drive :class:`~sim_client.worlds.maze.controller.RouteDriver` from the reset position (or
    ``start``) through the variant's open cells to the goal cell (or the point ``goal``); the
    positions visited until it reaches the goal's centre, (T, 2)."""
    from sim_client.worlds.maze.controller import RouteDriver
    from sim_client.worlds.maze.env import MazeEnv

    env = MazeEnv(layout, variant)
    try:
        obs, _ = env.reset(seed=seed, options=None if start is None else {"start": start})
        drive = RouteDriver.to_goal(layout, variant, obs["achieved_goal"], layout.goal if goal is None else goal,
                                    switch_radius=0.2)
        pts = [obs["achieved_goal"]]
        for _ in range(max_steps):
            o = obs["observation"]
            obs, *_ = env.step(drive(o[:2], o[2:]))
            pts.append(obs["achieved_goal"])
            if drive.done:
                break
    finally:
        env.close()
    return np.asarray(pts)
