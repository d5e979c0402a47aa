"""Goals other than a maze's task goal, for a goal-conditioned planner, on any maze layout
(``World.sample_goals``, ``goal_demo``, ``goal_policy``; :func:`~sim_client.worlds.maze.world.maze_world`
binds the layout and spec): seeded valid goals spread over a target's open cells, a demo the maze
worlds' BFS/waypoint controller drives to a goal through the target's open cells, and the
route-knowing expert to that goal. A goal is a point (x, y) in the maze frame; an episode's goal is
``MazeEnv.reset(options={"goal": g})``.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from shared.specs import WorldSpec
from sim_client.worlds.maze.layout import MazeLayout, cell_of

# A goal lies within this distance of its cell's centre along each axis (a cell is 1 unit wide):
# the goal disc (radius 0.5) then stays clear of the walls' corners for the ball to reach its centre.
GOAL_JITTER = 0.25


def sample_goals(layout: MazeLayout, target: str, k: int, seed: int = 0) -> np.ndarray:
    """``k`` goals (k, 2) spread over the open cells of ``target`` but the start cells: the cells in a
    seeded order, cycled when ``k`` exceeds their number, each goal uniform within ``GOAL_JITTER`` of
    its cell's centre."""
    starts = set(layout.starts)
    cells = [c for c in layout.free_cells(layout.check_variant(target)) if c not in starts]
    if not cells:
        raise ValueError(f"{target}: the maze has no open cell other than its start")
    rng = np.random.default_rng([int(seed), 7919])
    order = rng.permutation(len(cells))
    picks = [cells[order[i % len(cells)]] for i in range(int(k))]
    return np.asarray(picks, dtype=np.float64).reshape(-1, 2) + rng.uniform(-GOAL_JITTER, GOAL_JITTER, (int(k), 2))


def goal_cell_open(layout: MazeLayout, target: str, goal) -> bool:
    """Whether ``goal`` lies in an open cell of ``target`` (a goal in a wall cannot be reached)."""
    return tuple(int(v) for v in cell_of(np.asarray(goal, dtype=float))) in set(layout.free_cells(target))


def goal_demo(layout: MazeLayout, spec: WorldSpec, target: str, goal, seed: int = 0, max_steps: int = 1000) -> np.ndarray:
    """A demo to ``goal``: the controller from the reset position through ``target``'s open cells; the
    positions it visits until it reaches the goal point, (T, 2)."""
    from sim_client.worlds.maze.demo import route_demo

    layout.check_variant(target)
    g = spec.check_goal(goal)
    return route_demo(layout, target, seed=seed, goal=g, max_steps=max_steps)


def goal_policy(layout: MazeLayout, spec: WorldSpec, target: str, goal) -> Callable[[dict], np.ndarray]:
    """The route-knowing expert to ``goal`` for one episode: the controller along the BFS route from
    wherever the episode starts, then the PD law holding the goal point (no action noise)."""
    from sim_client.controllers import pd_action
    from sim_client.worlds.maze.controller import RouteDriver

    layout.check_variant(target)
    g = spec.check_goal(goal)
    drive: list = []

    def act(obs) -> np.ndarray:
        o = obs["observation"]
        if not drive:
            drive.append(RouteDriver.to_goal(layout, target, o[:2], g, switch_radius=0.2))
        d = drive[0]
        return d(o[:2], o[2:]) if not d.done else pd_action(o[:2], o[2:], g)
    return act
