"""The large maze: D4RL maze2d-large's 12 x 9 map (gymnasium-robotics's LARGE_MAZE) from the far
corner (row 1, col 1) to D4RL's goal cell (row 7, col 9), 800-step episodes as in D4RL. Source has
every passage open; each target blocks passages so that the shortest route changes: T1 and T3 close
the middle way down and leave only a long detour over the top (22 moves instead of 14, by the inner
and by the outer top-right corridor), T2 closes the top and the upper-left corridor (the other way
round the left, 14 moves). Everything else comes from the map (``maze_world``)."""
from __future__ import annotations

from functools import partial

from sim_client.worlds.base import Column
from sim_client.worlds.maze.layout import layout_from_rows
from sim_client.worlds.maze.world import MSTT_PRESET, STUDENT_TRAINING, d4rl_score, maze_world

GRID = [[1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1],
        [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 1],
        [1, 0, 1, 1, 0, 1, 0, 1, 0, 1, 0, 1],
        [1, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1],
        [1, 0, 1, 1, 1, 1, 0, 1, 1, 1, 0, 1],
        [1, 0, 0, 1, 0, 1, 0, 0, 0, 0, 0, 1],
        [1, 1, 0, 1, 0, 1, 0, 1, 0, 1, 1, 1],
        [1, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1],
        [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]]

# blocked cells, maze frame (x = column, y = row from the bottom)
TARGETS = {
    "T1": ((6, 4), (2, 5), (9, 7)),     # the middle way down, the lower-left corridor, the outer top-right
    "T2": ((2, 7), (6, 6)),             # the upper-left corridor, the way up to the top
    "T3": ((7, 3), (3, 7), (9, 5)),     # the middle way across, the upper-left corridor, the inner top-right
}
LAYOUT = layout_from_rows(GRID, start_rowcol=(1, 1), goal_rowcol=(7, 9), targets=TARGETS, settings={"episode_len": 800})
ENV_IDS = {v: f"mstt/Maze2DLarge-{v}-v0" for v in LAYOUT.variants}
# Diffuser (docs/mazes.md): the three-path maze's controller and U-Net, over D4RL's large-maze
# horizon of 384 steps (48 knots at a stride of 8)
DIFFUSER_PRESET = {"diffuser.tracking": '{"kp": 1.0, "kd": 10.0, "feedforward": false}',
                   "diffuser.velocity_dims": [2, 3], "diffuser.horizon": 384, "diffuser.stride": 8,
                   "diffuser.dim_mults": [1, 2, 2], "diffuser.steps": 12000, "diffuser.fused_adam": True}
# MSTT: the maze preset sampled by a two-step student of its 48 x 16 DDIM chain (docs/mazes.md, "A
# two-step student": the one-step student lost 5 % of T1's return and the D4RL score fell below 160,
# the DDIM chain itself plans slower than 10 ms on an AVX2 CPU)
LARGE_MSTT_PRESET = {**MSTT_PRESET, "plan.sampler": "distilled", "distill.student_steps": 2, **STUDENT_TRAINING}
# D4RL maze2d-large's references of the normalized score (random and expert returns)
D4RL_REF = (6.7, 273.99)

WORLD = maze_world(
    LAYOUT, name="maze2d_large", env_ids=ENV_IDS, title="Maze2D large",
    description="D4RL maze2d-large's map (PointMaze), D4RL-style noisy waypoint controller.",
    metrics=partial(d4rl_score, *D4RL_REF),
    columns=(Column("Return", "return"), Column("Steps", "steps"), Column("Goal", "goal_rate", "percent"),
             Column("D4RL score", "d4rl_score")),
    train_presets={"mstt": dict(LARGE_MSTT_PRESET), "diffuser": DIFFUSER_PRESET},
)
