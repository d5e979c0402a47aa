"""The three-path Maze2D's environment and its map's named pieces, all derived from the layout
(``spec.py``): the generic maze environment on this map (``sim_client.worlds.maze.env``)."""
from __future__ import annotations

from typing import Dict, List, Optional, Tuple

import numpy as np

from sim_client.worlds.maze.env import MazeEnv
from sim_client.worlds.maze.layout import cell_of, corners  # noqa: F401  (cell_of: part of this module's names)
from sim_client.worlds.maze2d.spec import BASE_MAP, LAYOUT, OPEN_ROUTE, SPEC as MAZE2D  # noqa: F401

Cell = Tuple[int, int]  # (x, y) in the maze frame

N_ROWS, N_COLS = LAYOUT.n_rows, LAYOUT.n_cols
OFFSET = LAYOUT.offset                      # (3.0, 2.5): maze = mujoco + OFFSET
START: Cell = LAYOUT.starts[0]
GOAL: Cell = LAYOUT.goal
BLOCKED: Dict[str, Tuple[Cell, ...]] = {v: LAYOUT.blocked(v) for v in LAYOUT.variants}
VARIANTS = LAYOUT.variants
# Corners of the three routes (maze frame), start to goal, and the cells only one route passes
# through (which route a piece of trajectory took): both from the map.
ROUTES: Dict[str, Tuple[Cell, ...]] = {OPEN_ROUTE[t]: tuple(corners(LAYOUT.route(t))) for t in LAYOUT.targets}
ROUTE_CELLS: Dict[str, Tuple[Cell, ...]] = {OPEN_ROUTE[t]: c for t, c in LAYOUT.route_cells().items()}


def check_variant(variant: str) -> str:
    if variant not in BLOCKED:
        raise ValueError(f"unknown Maze2D variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    return variant


def cell_rowcol(cell: Cell) -> Tuple[int, int]:
    return LAYOUT.cell_rowcol(cell)


def maze_map(variant: str = "Source") -> List[List[int]]:
    return LAYOUT.maze_map(check_variant(variant))


def free_cells(variant: str = "Source") -> List[Cell]:
    return LAYOUT.free_cells(check_variant(variant))


def wall_cells(variant: str = "Source") -> List[Cell]:
    return LAYOUT.wall_cells(check_variant(variant))


def shortest_path(start: Cell, goal: Cell, variant: str = "Source",
                  rng: Optional[np.random.Generator] = None) -> List[Cell]:
    return LAYOUT.shortest_path(start, goal, check_variant(variant), rng)


def route_waypoints(route: str, spacing: float = 1.0) -> np.ndarray:
    """The cell centres along a route (corners and every cell between), maze frame, (K, 2)."""
    c = np.asarray(ROUTES[route], dtype=float)
    pts = [c[0]]
    for a, b in zip(c[:-1], c[1:]):
        n = int(round(np.linalg.norm(b - a) / spacing))
        for i in range(1, n + 1):
            pts.append(a + (b - a) * i / n)
    return np.asarray(pts)


class Maze2DEnv(MazeEnv):
    """The three-path PointMaze: ``MazeEnv`` on this map (observation, reward and reset there)."""

    def __init__(self, variant: str = "Source", render_mode: Optional[str] = None, position_noise: float = 0.25):
        super().__init__(LAYOUT, check_variant(variant), render_mode=render_mode, position_noise=position_noise)
        self.spec_w = MAZE2D
