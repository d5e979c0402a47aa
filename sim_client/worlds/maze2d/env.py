"""The three-path Maze2D worlds (gymnasium-robotics PointMaze underneath), in the maze frame.

Maze frame: the centre of the cell in column ``c`` and row-from-the-bottom ``r`` is at
``(x, y) = (c, r)``; one unit per cell. PointMaze's own frame is centred on the map, so
``maze = mujoco + OFFSET``.

::

    row 0: 1 1 1 1 1 1 1        y=5
    row 1: 1 0 0 0 0 0 1        y=4   start (1,1), goal (4,4)
    row 2: 1 0 1 0 1 0 1        y=3
    row 3: 1 0 1 0 1 0 1        y=2   T1 blocks (3,2),(5,2); T2 (1,2),(5,2); T3 (1,2),(3,2)
    row 4: 1 0 0 0 0 0 1        y=1
    row 5: 1 1 1 1 1 1 1        y=0
"""
from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sim_client.worlds.maze2d.spec import SPEC as MAZE2D

Cell = Tuple[int, int]  # (x, y) in the maze frame

BASE_MAP: List[List[int]] = [
    [1, 1, 1, 1, 1, 1, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 0, 1, 0, 1, 0, 1],
    [1, 0, 1, 0, 1, 0, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 1, 1, 1, 1, 1, 1],
]
N_ROWS, N_COLS = len(BASE_MAP), len(BASE_MAP[0])
OFFSET = np.array([N_COLS / 2 - 0.5, N_ROWS / 2 - 0.5])  # (3.0, 2.5)

START: Cell = (1, 1)
GOAL: Cell = (4, 4)
BLOCKED: Dict[str, Tuple[Cell, ...]] = {
    "Source": (),
    "T1": ((3, 2), (5, 2)),
    "T2": ((1, 2), (5, 2)),
    "T3": ((1, 2), (3, 2)),
}
VARIANTS = tuple(BLOCKED)
# Corners of the three routes (maze frame), start to goal.
ROUTES: Dict[str, Tuple[Cell, ...]] = {
    "A": ((1, 1), (1, 4), (4, 4)),
    "B": ((1, 1), (3, 1), (3, 4), (4, 4)),
    "C": ((1, 1), (5, 1), (5, 4), (4, 4)),
}
OPEN_ROUTE = {"T1": "A", "T2": "B", "T3": "C"}
# The cells only one route passes through: used to tell which route a piece of trajectory took.
ROUTE_CELLS: Dict[str, Tuple[Cell, ...]] = {
    "A": ((1, 2), (1, 3)),
    "B": ((3, 2), (3, 3)),
    "C": ((5, 2), (5, 3)),
}


def check_variant(variant: str) -> str:
    if variant not in BLOCKED:
        raise ValueError(f"unknown Maze2D variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    return variant


def cell_rowcol(cell: Cell) -> Tuple[int, int]:
    """Maze-frame cell (x, y) -> (row, col) of the maze map."""
    x, y = cell
    return N_ROWS - 1 - y, x


def maze_map(variant: str = "Source") -> List[List[int]]:
    """The maze map of a variant (row 0 on top, 1 = wall)."""
    m = [row[:] for row in BASE_MAP]
    for cell in BLOCKED[check_variant(variant)]:
        r, c = cell_rowcol(cell)
        m[r][c] = 1
    return m


def free_cells(variant: str = "Source") -> List[Cell]:
    m = maze_map(variant)
    return [(c, N_ROWS - 1 - r) for r in range(N_ROWS) for c in range(N_COLS) if m[r][c] == 0]


def wall_cells(variant: str = "Source") -> List[Cell]:
    m = maze_map(variant)
    return [(c, N_ROWS - 1 - r) for r in range(N_ROWS) for c in range(N_COLS) if m[r][c] == 1]


def cell_of(xy: np.ndarray) -> np.ndarray:
    """Maze-frame positions (..., 2) -> integer cells (..., 2)."""
    return np.floor(np.asarray(xy) + 0.5).astype(int)


def shortest_path(start: Cell, goal: Cell, variant: str = "Source",
                  rng: Optional[np.random.Generator] = None) -> List[Cell]:
    """Cells from start to goal through the free-cell graph (BFS; ties broken at random if rng is given)."""
    free = set(free_cells(variant))
    if start not in free or goal not in free:
        raise ValueError(f"start {start} or goal {goal} is not a free cell of {variant}")
    moves = [(1, 0), (-1, 0), (0, 1), (0, -1)]
    prev: Dict[Cell, Optional[Cell]] = {start: None}
    queue = deque([start])
    while queue:
        cur = queue.popleft()
        if cur == goal:
            break
        order = moves if rng is None else [moves[i] for i in rng.permutation(4)]
        for dx, dy in order:
            nxt = (cur[0] + dx, cur[1] + dy)
            if nxt in free and nxt not in prev:
                prev[nxt] = cur
                queue.append(nxt)
    if goal not in prev:
        raise ValueError(f"no path from {start} to {goal} in {variant}")
    path = [goal]
    while prev[path[-1]] is not None:
        path.append(prev[path[-1]])
    return path[::-1]


def route_waypoints(route: str, spacing: float = 1.0) -> np.ndarray:
    """The cell centres along a route (corners and every cell between), maze frame, (K, 2)."""
    corners = np.asarray(ROUTES[route], dtype=float)
    pts = [corners[0]]
    for a, b in zip(corners[:-1], corners[1:]):
        n = int(round(np.linalg.norm(b - a) / spacing))
        for i in range(1, n + 1):
            pts.append(a + (b - a) * i / n)
    return np.asarray(pts)


class Maze2DEnv(gym.Env):
    """Three-path PointMaze in the maze frame.

    Observation: ``{"observation": [x, y, vx, vy], "achieved_goal": [x, y], "desired_goal": [4, 4]}``.
    Reward 1.0 while within 0.5 of the goal, else 0; never terminates (the agent keeps earning);
    the registered ids truncate at 350 steps.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, variant: str = "Source", render_mode: Optional[str] = None,
                 position_noise: float = 0.25):
        from sim_client.worlds.base import import_gymnasium_robotics

        import_gymnasium_robotics()        # (quietly: see there)
        from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv

        self.variant = check_variant(variant)
        self.spec_w = MAZE2D
        self.render_mode = render_mode
        self.position_noise = float(position_noise)
        self._pm = PointMazeEnv(maze_map=maze_map(variant), render_mode=render_mode,
                                continuing_task=True, reset_target=False)
        # gymnasium-robotics writes the maze's XML to /tmp/ant_maze<time>.xml and never removes it
        # (one file per environment built); the model is in memory now, so the file can go.
        xml = getattr(self._pm, "tmp_xml_file_path", None)
        if xml and Path(xml).name.startswith("ant_maze"):
            Path(xml).unlink(missing_ok=True)
        self.goal = np.asarray(MAZE2D.goal, dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        box = lambda n: spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)  # noqa: E731
        self.observation_space = spaces.Dict(
            {"observation": box(4), "achieved_goal": box(2), "desired_goal": box(2)})

    # --- helpers -------------------------------------------------------------------------
    @property
    def sim(self):
        """The underlying MuJoCo PointEnv (no task logic)."""
        return self._pm.point_env

    def _obs(self, point_obs: np.ndarray) -> Dict[str, np.ndarray]:
        o = np.asarray(point_obs, dtype=np.float64).copy()
        o[:2] += OFFSET
        return {"observation": o, "achieved_goal": o[:2].copy(), "desired_goal": self.goal.copy()}

    def set_state(self, xy: Sequence[float], vel: Sequence[float] = (0.0, 0.0)) -> Dict[str, np.ndarray]:
        """Teleport the ball (maze frame); returns the new observation."""
        qpos = np.asarray(xy, dtype=np.float64) - OFFSET
        self.sim.set_state(qpos, np.asarray(vel, dtype=np.float64))
        return self._obs(np.concatenate([self.sim.data.qpos, self.sim.data.qvel]))

    def state(self) -> np.ndarray:
        return self._obs(np.concatenate([self.sim.data.qpos, self.sim.data.qvel]))["observation"]

    def _info(self, xy: np.ndarray) -> dict:
        return {"success": bool(np.linalg.norm(xy - self.goal) <= MAZE2D.goal_radius)}

    # --- gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        start = np.asarray(START, dtype=np.float64)
        if options and "start" in options:
            start = np.asarray(options["start"], dtype=np.float64)
        noise = self.np_random.uniform(-self.position_noise, self.position_noise, size=2)
        # Let PointMaze seed its own generators, then put the ball and goal where we want them.
        self._pm.reset(seed=None if seed is None else int(seed),
                       options={"reset_cell": np.array(cell_rowcol(START)),
                                "goal_cell": np.array(cell_rowcol(GOAL))})
        self._pm.goal = self.goal - OFFSET
        self._pm.update_target_site_pos()
        obs = self.set_state(start + noise, (0.0, 0.0))
        return obs, self._info(obs["achieved_goal"])

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        point_obs, _, _, _, _ = self.sim.step(a)
        obs = self._obs(point_obs)
        info = self._info(obs["achieved_goal"])
        reward = 1.0 if info["success"] else 0.0
        return obs, reward, False, False, info

    def render(self):
        return self.sim.render()

    def close(self):
        self._pm.close()
