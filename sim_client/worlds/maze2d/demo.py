"""The built-in Maze2D demo: the maze worlds' waypoint controller along the target's open route."""
from __future__ import annotations

import numpy as np

from sim_client.worlds.maze.demo import route_demo
from sim_client.worlds.maze2d.spec import LAYOUT, OPEN_ROUTE


def maze2d_demo(target: str, seed: int = 0) -> np.ndarray:
    """Drive the waypoint controller along the target's open route; positions until the goal centre."""
    if target not in OPEN_ROUTE:
        raise ValueError(f"unknown Maze2D target {target!r}; choose one of {', '.join(OPEN_ROUTE)}")
    return route_demo(LAYOUT, target, seed=seed)
