"""The three-path Maze2D: its map and world spec (plain data, cheap to import).

Maze frame: the centre of the cell in column ``c`` and row-from-the-bottom ``r`` is at
``(x, y) = (c, r)``; one unit per cell::

    row 0: 1 1 1 1 1 1 1        y=5
    row 1: 1 0 0 0 0 0 1        y=4   start (1,1), goal (4,4)
    row 2: 1 0 1 0 1 0 1        y=3
    row 3: 1 0 1 0 1 0 1        y=2   T1 blocks (3,2),(5,2); T2 (1,2),(5,2); T3 (1,2),(3,2)
    row 4: 1 0 0 0 0 0 1        y=1
    row 5: 1 1 1 1 1 1 1        y=0

Source has all three routes open (A up the left, B through the middle, C up the right); each
target leaves one open.
"""
from sim_client.worlds.maze.layout import layout_from_rows
from sim_client.worlds.maze.world import maze_spec

BASE_MAP = [
    [1, 1, 1, 1, 1, 1, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 0, 1, 0, 1, 0, 1],
    [1, 0, 1, 0, 1, 0, 1],
    [1, 0, 0, 0, 0, 0, 1],
    [1, 1, 1, 1, 1, 1, 1],
]
LAYOUT = layout_from_rows(BASE_MAP, start_rowcol=(4, 1), goal_rowcol=(1, 4),
                          targets={"T1": ((3, 2), (5, 2)), "T2": ((1, 2), (5, 2)), "T3": ((1, 2), (3, 2))})
# the name each target's open route goes by
OPEN_ROUTE = {"T1": "A", "T2": "B", "T3": "C"}

SPEC = maze_spec(LAYOUT, "maze2d", horizon=32, episode_len=350)
