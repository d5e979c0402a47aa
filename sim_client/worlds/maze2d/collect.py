"""The Maze2D Source dataset: the maze worlds' collector (``sim_client.worlds.maze.collect``) on
this map."""
from __future__ import annotations

from typing import Dict

import numpy as np

from sim_client.worlds.maze.collect import MazeCollectConfig  # noqa: F401  (this world's settings)
from sim_client.worlds.maze.collect import collect_maze
from sim_client.worlds.maze2d.spec import LAYOUT, SPEC


def collect_maze2d(cfg: MazeCollectConfig, progress: bool = True) -> Dict[str, np.ndarray]:
    return collect_maze(LAYOUT, SPEC, cfg, progress=progress)
