"""The built-in Maze2D demo: the waypoint controller along the target's open route."""
from __future__ import annotations

import numpy as np

from sim_client.controllers import WaypointFollower
from sim_client.worlds.maze2d.env import OPEN_ROUTE, Maze2DEnv, route_waypoints


def maze2d_demo(target: str, seed: int = 0) -> np.ndarray:
    """Drive the waypoint controller along the target's open route; positions until the goal centre."""
    if target not in OPEN_ROUTE:
        raise ValueError(f"unknown Maze2D target {target!r}; choose one of {', '.join(OPEN_ROUTE)}")
    env = Maze2DEnv(target)
    obs, _ = env.reset(seed=seed)
    follow = WaypointFollower(route_waypoints(OPEN_ROUTE[target]), switch_radius=0.2)
    pts = [obs["achieved_goal"]]
    for _ in range(1000):
        o = obs["observation"]
        obs, *_ = env.step(follow(o[:2], o[2:]))
        pts.append(obs["achieved_goal"])
        if follow.done:
            break
    env.close()
    return np.asarray(pts)
