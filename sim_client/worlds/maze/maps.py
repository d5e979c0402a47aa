"""Named layouts: gymnasium-robotics's PointMaze maps with D4RL's maze2d goal cells and episode lengths.

The grids come from ``gymnasium_robotics.envs.maze.maps`` (imported on first use). D4RL's maze2d
tasks fix the goal cell (its 'G': U-maze row 1 col 1, medium row 6 col 6, large row 7 col 9) and
reset the ball to a random open cell; a world here starts from one cell, so the start is the other
end of the maze: gymnasium-robotics's reset cell 'r' of its diverse-goal maps (row 1 col 1) for
medium and large, and the U's other arm (row 3 col 1) for the U-maze.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Tuple

from sim_client.worlds.maze.layout import MapError, MazeLayout, layout_from_rows, parse_map

# name -> (gymnasium_robotics.envs.maze.maps attribute, start (row, col), goal (row, col), D4RL's
# episode length for the maze2d task on that map)
NAMED: Dict[str, Tuple[str, Tuple[int, int], Tuple[int, int], int]] = {
    "umaze": ("U_MAZE", (3, 1), (1, 1), 300),
    "medium": ("MEDIUM_MAZE", (1, 1), (6, 6), 600),
    "large": ("LARGE_MAZE", (1, 1), (7, 9), 800),
}


def named_layout(name: str, targets=None, settings=None) -> MazeLayout:
    """A named layout (``umaze``, ``medium``, ``large``), optionally with target variants."""
    if name not in NAMED:
        raise MapError(f"unknown maze layout {name!r}; named layouts: {', '.join(NAMED)} (or a map file)")
    from sim_client.worlds.base import import_gymnasium_robotics

    import_gymnasium_robotics()        # (quietly)
    from gymnasium_robotics.envs.maze import maps

    attr, start, goal, episode_len = NAMED[name]
    return layout_from_rows(getattr(maps, attr), start, goal, targets, {"episode_len": episode_len, **dict(settings or {})})


def load_layout(source: str) -> MazeLayout:
    """A layout from a map source: map text (several lines), a map file's path, or a named layout."""
    if "\n" in source:
        return parse_map(source, "map text")
    path = Path(source)
    if path.is_file():
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise MapError(f"{path}: cannot read ({type(e).__name__})") from None
        return parse_map(text, str(path))
    if source in NAMED:
        return named_layout(source)
    raise MapError(f"--map {source!r}: no such file and not a named layout ({', '.join(NAMED)})")
