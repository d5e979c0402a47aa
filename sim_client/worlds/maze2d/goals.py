"""Goals other than the task's (4, 4), for a goal-conditioned planner: seeded valid goals spread over a
target's open cells, a demo the BFS/waypoint controller drives to a goal through the target's open
cells, and the route-knowing expert to that goal (``World.sample_goals``, ``goal_demo``,
``goal_policy``)."""
from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from sim_client.worlds.maze2d.spec import SPEC

# A goal lies within this distance of its cell's centre along each axis (a cell is 1 unit wide):
# the goal disc (radius 0.5) then stays clear of the walls' corners for the ball to reach its centre.
GOAL_JITTER = 0.25


def sample_goals(target: str, k: int, seed: int = 0) -> np.ndarray:
    """``k`` goals (k, 2) spread over the open cells of ``target`` but the start's: the cells in a seeded
    order, cycled when ``k`` exceeds their number, each goal uniform within ``GOAL_JITTER`` of its
    cell's centre."""
    from sim_client.worlds.maze2d.env import START, check_variant, free_cells

    cells = [c for c in free_cells(check_variant(target)) if c != START]
    rng = np.random.default_rng([int(seed), 7919])
    order = rng.permutation(len(cells))
    picks = [cells[order[i % len(cells)]] for i in range(int(k))]
    return np.asarray(picks, dtype=np.float64) + rng.uniform(-GOAL_JITTER, GOAL_JITTER, (int(k), 2))


def route_driver(target: str, start, goal, switch_radius: float = 0.2):
    """The waypoint PD controller (D4RL's gains) through the BFS route of ``target``'s open cells from
    the cell of ``start`` to the cell of ``goal``, ending at ``goal`` itself."""
    from sim_client.controllers import WaypointFollower
    from sim_client.worlds.maze2d.env import cell_of, shortest_path

    s = tuple(int(v) for v in cell_of(np.asarray(start, dtype=float)))
    g_pt = np.asarray(goal, dtype=float)
    g = tuple(int(v) for v in cell_of(g_pt))
    pts = np.asarray(shortest_path(s, g, target), dtype=float)
    pts[-1] = g_pt
    return WaypointFollower(pts, switch_radius=switch_radius)


def goal_demo(target: str, goal, seed: int = 0, max_steps: int = 1000) -> np.ndarray:
    """A demo to ``goal``: the controller from the reset position through ``target``'s open cells; the
    positions it visits until it reaches the goal point, (T, 2)."""
    from sim_client.worlds.maze2d.env import Maze2DEnv

    goal = SPEC.check_goal(goal)
    env = Maze2DEnv(target)
    try:
        obs, _ = env.reset(seed=seed, options={"goal": goal})
        follow = route_driver(target, obs["achieved_goal"], goal)
        pts = [obs["achieved_goal"]]
        for _ in range(max_steps):
            o = obs["observation"]
            obs, *_ = env.step(follow(o[:2], o[2:]))
            pts.append(obs["achieved_goal"])
            if follow.done:
                break
    finally:
        env.close()
    return np.asarray(pts)


def goal_policy(target: str, goal) -> Callable[[dict], np.ndarray]:
    """The route-knowing expert to ``goal`` for one episode: the controller along the BFS route from
    wherever the episode starts, then the PD law holding the goal point (no action noise)."""
    from sim_client.controllers import pd_action

    goal = np.asarray(goal, dtype=float)
    drive: list = []

    def act(obs) -> np.ndarray:
        o = obs["observation"]
        if not drive:
            drive.append(route_driver(target, o[:2], goal))
        d = drive[0]
        return d(o[:2], o[2:]) if not d.done else pd_action(o[:2], o[2:], goal)
    return act


def goal_cell_open(target: str, goal) -> Optional[bool]:
    """Whether ``goal`` lies in an open cell of ``target`` (a goal in a wall cannot be reached)."""
    from sim_client.worlds.maze2d.env import cell_of, free_cells

    return tuple(int(v) for v in cell_of(np.asarray(goal, dtype=float))) in set(free_cells(target))
