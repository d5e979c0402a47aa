"""The one BFS/waypoint controller of the maze worlds. Plain computation: no simulator, no I/O.

Everything that drives a ball through a maze here is this controller over the map's cell graph
(:class:`~sim_client.worlds.maze.layout.MazeLayout`): D4RL's waypoint PD law
``a = p_gain * (waypoint - pos) + d_gain * vel`` (gains 10 and -1, clipped to [-1, 1]) toward the
next cell centre of a BFS route, advancing to the following waypoint within ``switch_radius``.

- :class:`RouteDriver` drives from any open position to a goal cell or point through one
  variant's open cells (or along given waypoints), then holds the goal: the built-in demos, the
  route-knowing expert, and anything else that needs "go there through these cells" (a goal
  given at test time, a demo to a chosen cell).
- :class:`RandomGoalDriver` is the data-collection protocol of D4RL / Minari PointMaze: a BFS
  route to a uniformly random goal cell (ties broken at random, waypoints jittered), Gaussian
  action noise, a new goal once the current one is reached (or after ``stuck_steps``), no resets.

Both are policies ``(pos, vel) -> action``; the caller steps the simulator.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from sim_client.controllers import WaypointFollower, pd_action
from sim_client.worlds.maze.layout import Cell, MazeLayout, cell_of


def route_waypoints(layout: MazeLayout, start, goal, variant: str = "Source", include_start: bool = True,
                    rng: Optional[np.random.Generator] = None) -> np.ndarray:
    """Cell centres of the BFS route from the cell of ``start`` (a position) to ``goal`` (a cell or
    a point: the last waypoint is the point itself), maze frame, (K, 2). ``include_start``: the start
    cell's centre first (the ball settles in its cell before it turns)."""
    s = tuple(int(v) for v in cell_of(np.asarray(start, dtype=float)))
    g_pt = np.asarray(goal, dtype=float)
    g = tuple(int(v) for v in cell_of(g_pt))
    path = layout.shortest_path(s, g, variant, rng)
    pts = np.asarray(path if include_start else path[1:] or path[-1:], dtype=float)
    pts[-1] = g_pt
    return pts


class RouteDriver(WaypointFollower):
    """PD waypoint driver along a route, then it holds the last waypoint (the goal).

    ``RouteDriver.to_goal(layout, variant, start, goal)`` routes through the variant's open cells;
    ``RouteDriver(waypoints)`` follows given points. ``done`` turns true once the last waypoint is
    within ``switch_radius``; from then on the action is the PD law toward it."""

    def __init__(self, waypoints, switch_radius: float = 0.2, p_gain: float = 10.0, d_gain: float = -1.0):
        waypoints = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
        if len(waypoints) == 0:
            raise ValueError("a route needs at least one waypoint")
        super().__init__(waypoints, switch_radius, p_gain, d_gain)

    @classmethod
    def to_goal(cls, layout: MazeLayout, variant: str, start, goal, **kw) -> "RouteDriver":
        return cls(route_waypoints(layout, start, goal, variant), **kw)

    @property
    def goal(self) -> np.ndarray:
        return self.waypoints[-1]


@dataclass
class RandomGoalSettings:
    action_noise: float = 0.5        # sigma of the Gaussian added to the PD action, then clipped to [-1, 1]
    p_gain: float = 10.0
    d_gain: float = -1.0
    waypoint_jitter: float = 0.2     # uniform jitter of each waypoint around its cell centre
    switch_radius: float = 0.25      # advance to the next waypoint within this distance
    goal_radius: float = 0.3         # the goal cell counts as reached within this distance of its waypoint
    stuck_steps: int = 600           # re-plan toward a new goal after this many steps without reaching one


class RandomGoalDriver:
    """The data controller: BFS routes to uniformly random goal cells of one variant.

    Per step: ``act(pos, vel)`` (advance the waypoint, PD action plus noise, clipped), the caller
    steps the simulator, then ``observe(next_pos)`` (a new goal once this one is reached or after
    ``stuck_steps``). All randomness comes from ``rng``, in that order, so a seed fixes the data."""

    def __init__(self, layout: MazeLayout, settings: RandomGoalSettings, rng: np.random.Generator,
                 variant: str = "Source"):
        self.layout, self.cfg, self.rng, self.variant = layout, settings, rng, variant
        self.cells = layout.free_cells(variant)
        self.goal = np.zeros(2)
        self.waypoints = np.zeros((1, 2))
        self.i, self.since = 0, 0

    def new_goal(self, pos) -> None:
        here: Cell = tuple(int(v) for v in cell_of(pos))
        goal = here
        while goal == here:
            goal = self.cells[self.rng.integers(len(self.cells))]
        path = self.layout.shortest_path(here, goal, self.variant, self.rng)[1:]
        j = self.cfg.waypoint_jitter
        self.waypoints = np.asarray(path, dtype=float) + self.rng.uniform(-j, j, (len(path), 2))
        self.goal = np.asarray(goal, dtype=float)
        self.i, self.since = 0, 0

    def act(self, pos, vel) -> np.ndarray:
        c = self.cfg
        while self.i < len(self.waypoints) - 1 and np.linalg.norm(self.waypoints[self.i] - pos) < c.switch_radius:
            self.i += 1
        a = pd_action(pos, vel, self.waypoints[self.i], c.p_gain, c.d_gain) + self.rng.normal(0.0, c.action_noise, 2)
        return np.clip(a, -1.0, 1.0)

    def observe(self, pos) -> bool:
        """After a step: True when a new goal was drawn."""
        self.since += 1
        reached = self.i == len(self.waypoints) - 1 and np.linalg.norm(self.waypoints[-1] - pos) < self.cfg.goal_radius
        if reached or self.since > self.cfg.stuck_steps:
            self.new_goal(pos)
            return True
        return False
