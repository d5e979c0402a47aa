"""Goals other than the task's, for a goal-conditioned planner on FetchReach with the box: seeded valid
goals on both sides of the box and at different heights, a safe route to any goal (straight, or
round the box's near side), a demo the route follower drives along it, and the route-knowing expert
(``World.sample_goals``, ``goal_demo``, ``goal_policy``)."""
from __future__ import annotations

from typing import Callable, List

import numpy as np

from sim_client.worlds.fetch.env import (BOX_HIGH, BOX_LOW, START, WORKSPACE_HIGH, WORKSPACE_LOW, box_distance)
from sim_client.worlds.fetch.spec import SPEC

# A route keeps this clearance from the box (the built-in demo's legs keep 0.1 from the faces they pass).
ROUTE_CLEARANCE = 0.08
# Round the box's near side: past its front-left corner, then up its left face (x below the box).
VIA_FRONT = np.array([1.2, 0.6])
VIA_BEHIND = np.array([1.2, 1.1])
# Goals: within the workspace, the gripper's floor 2 cm above the table, at least this far from the box
# and from the start, on a safe route of at most MAX_ROUTE metres (about 35 steps at full speed, of 50).
GOAL_Z_MIN = 0.42
GOAL_BOX_CLEARANCE = SPEC.goal_radius + 0.03
GOAL_START_DISTANCE = 0.15
MAX_ROUTE = 1.05


def _clear(a: np.ndarray, b: np.ndarray, clearance: float, n: int = 50) -> bool:
    pts = a[None] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None]
    return bool(box_distance(pts).min() >= clearance)


def safe_route(start, goal, clearance: float = ROUTE_CLEARANCE) -> np.ndarray:
    """The shortest of the routes start -> goal, start -> front corner -> goal, start -> front corner ->
    behind the left face -> goal, start -> behind the left face -> goal whose legs keep ``clearance``
    from the box; the heights of the via points interpolated along the route. (K, 3) waypoints."""
    start, goal = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    best, best_len = None, np.inf
    for vias in ([], [VIA_FRONT], [VIA_FRONT, VIA_BEHIND], [VIA_BEHIND]):
        xy = np.array([start[:2]] + list(vias) + [goal[:2]])
        seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        frac = np.concatenate([[0.0], np.cumsum(seg)]) / max(seg.sum(), 1e-9)
        pts = np.column_stack([xy, start[2] + frac * (goal[2] - start[2])])
        if all(_clear(a, b, clearance) for a, b in zip(pts[:-1], pts[1:])):
            length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
            if length < best_len:
                best, best_len = pts, length
    if best is None:
        raise ValueError(f"no safe route from {np.round(start, 3).tolist()} to {np.round(goal, 3).tolist()} "
                         f"round the box with {clearance} m clearance")
    return best


def route_length(route: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(route, axis=0), axis=1).sum())


def valid_goal(goal) -> bool:
    """In the workspace (floor at ``GOAL_Z_MIN``), clear of the box and the start, on a safe route of at
    most ``MAX_ROUTE``."""
    g = np.asarray(goal, dtype=np.float64)
    low = np.array([WORKSPACE_LOW[0], WORKSPACE_LOW[1], GOAL_Z_MIN])
    if np.any(g < low) or np.any(g > WORKSPACE_HIGH):
        return False
    if float(box_distance(g)) < GOAL_BOX_CLEARANCE or np.linalg.norm(g - START) < GOAL_START_DISTANCE:
        return False
    try:
        return route_length(safe_route(START, g)) <= MAX_ROUTE
    except ValueError:
        return False


def sample_goals(target: str, k: int, seed: int = 0) -> np.ndarray:
    """``k`` valid goals (k, 3), alternately beyond the box (y above its far face, reached round its near
    side) and on the start's side of it (y below its near face, or left of it), at heights spread over
    the workspace's (stratified over ``k``)."""
    if target not in SPEC.targets:
        raise ValueError(f"unknown FetchReach target {target!r}; choose one of {', '.join(SPEC.targets)}")
    rng = np.random.default_rng([int(seed), 104729])
    heights = GOAL_Z_MIN + (rng.permutation(int(k)) + rng.uniform(0, 1, int(k))) / max(1, int(k)) * (
        WORKSPACE_HIGH[2] - GOAL_Z_MIN)
    out: List[np.ndarray] = []
    for i in range(int(k)):
        beyond = i % 2 == 0
        for _ in range(10_000):
            x = rng.uniform(WORKSPACE_LOW[0], WORKSPACE_HIGH[0])
            y = rng.uniform(BOX_HIGH[1], WORKSPACE_HIGH[1]) if beyond else rng.uniform(WORKSPACE_LOW[1], BOX_HIGH[1])
            g = np.array([x, y, heights[i]])
            if valid_goal(g) and (beyond or not (BOX_LOW[0] - 0.02 <= x and y >= BOX_LOW[1])):
                out.append(g)
                break
        else:       # pragma: no cover - the regions hold many valid goals
            raise RuntimeError("no valid FetchReach goal found")
    return np.asarray(out)


def goal_demo(target: str, goal, seed: int = 0, stop_radius: float = 0.02) -> np.ndarray:
    """A demo to ``goal``: the route follower along ``safe_route`` from the reset position, in the target
    world; the gripper positions until within ``stop_radius`` of the goal, (T, 3)."""
    from sim_client.worlds.fetch.control import RouteFollower
    from sim_client.worlds.fetch.env import FetchReachBoxEnv, count_entries, in_box

    goal = SPEC.check_goal(goal)
    env = FetchReachBoxEnv(target)
    try:
        obs, _ = env.reset(seed=seed, options={"goal": goal})
        follow = RouteFollower(safe_route(obs["achieved_goal"], goal))
        pts = [obs["achieved_goal"]]
        for _ in range(4 * SPEC.episode_len):
            obs, *_ = env.step(follow(obs["achieved_goal"]))
            pts.append(obs["achieved_goal"])
            if np.linalg.norm(obs["achieved_goal"] - goal) < stop_radius:
                break
    finally:
        env.close()
    pts = np.asarray(pts)
    if count_entries(pts) or in_box(pts).any():
        raise RuntimeError(f"the demo to {np.round(goal, 3).tolist()} entered the box")
    return pts


def goal_policy(target: str, goal) -> Callable[[dict], np.ndarray]:
    """The route-knowing expert to ``goal`` for one episode: the route follower along ``safe_route`` from
    where the episode starts (no action noise); it holds the goal at the end."""
    from sim_client.worlds.fetch.control import RouteFollower

    goal = np.asarray(goal, dtype=np.float64)
    follow: list = []

    def act(obs) -> np.ndarray:
        if not follow:
            follow.append(RouteFollower(safe_route(obs["achieved_goal"], goal)))
        return follow[0](obs["achieved_goal"])
    return act
