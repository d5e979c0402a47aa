"""The maze world from a map: ``sim-client collect --env maze --map FILE`` (a text map, see
``layout.py``) or ``--map umaze|medium|large`` (gymnasium-robotics's layouts with D4RL's goals).
Without ``--map`` it is the U-maze. A named maze with targets of its own is one ``maze_world``
call in its own folder (``maze2d``, ``maze2d_large``).

The package holds everything the maze worlds share: the layout and its routes (``layout.py``,
``maps.py``), the one BFS/waypoint controller (``controller.py``), the environment (``env.py``),
data, demos, the expert, the tracker, pictures and the demo family, and :func:`maze_world`.
"""
from __future__ import annotations

from sim_client.worlds.base import World
from sim_client.worlds.maze.layout import MazeLayout, layout_from_rows
from sim_client.worlds.maze.world import maze_world

# gymnasium-robotics's U_MAZE (tests/test_mazes.py checks it against the library), from the end of
# the U's lower arm to D4RL's goal cell, in D4RL's 300-step episodes
UMAZE = layout_from_rows([[1, 1, 1, 1, 1],
                          [1, 0, 0, 0, 1],
                          [1, 1, 1, 0, 1],
                          [1, 0, 0, 0, 1],
                          [1, 1, 1, 1, 1]], start_rowcol=(3, 1), goal_rowcol=(1, 1), settings={"episode_len": 300})


def env_ids(layout: MazeLayout) -> dict:
    return {v: f"mstt/Maze-{v}-v0" for v in layout.variants}


def configure(source: str) -> World:
    """The maze world of a map: a file, a named layout or map text (``World.configure``)."""
    from sim_client.worlds.maze.maps import load_layout

    layout = load_layout(source)
    return _world(layout, layout.to_text())


def _world(layout: MazeLayout, source) -> World:
    return maze_world(layout, name="maze", env_ids=env_ids(layout), title="Maze",
                      description="A maze from a map (sim-client --map), D4RL-style noisy waypoint controller.",
                      configure=configure, source=source)


WORLD = _world(UMAZE, None)
