"""The three-path Maze2D (PointMaze underneath): Source has all three routes open, T1/T2/T3 each
leave one open. Everything about this world lives in this folder; this entry names it for the registry."""
from __future__ import annotations

from functools import partial

from sim_client.worlds.base import Column, World, lazy, register_ids
from sim_client.worlds.maze2d.spec import SPEC

ENV_IDS = {v: f"mstt/Maze2D-{v}-v0" for v in ("Source",) + SPEC.targets}

# The paper's Table 1 (MSTT row), for the tables printed beside ours.
PAPER = {
    "mstt": {"T1": {"Return": "163.97±67.11", "Steps": "186.92±66.85", "Goal": "89%"},
             "T2": {"Return": "145.51±50.93", "Steps": "211.01±46.74", "Goal": "95%"},
             "T3": {"Return": "111.59±34.74", "Steps": "249.33±35.02", "Goal": "99%"}},
}
FLOORS = {"T1": 120, "T2": 120, "T3": 160}      # physical floor of Steps (route length / max speed)

WORLD = World(
    spec=SPEC,
    env_ids=ENV_IDS,
    register=partial(register_ids, ENV_IDS, "sim_client.worlds.maze2d.env:Maze2DEnv", SPEC.episode_len),
    collect=lazy("sim_client.worlds.maze2d.collect:collect"),
    obs_builder=lazy("sim_client.worlds.maze2d.collect:obs_builder"),
    demo=lazy("sim_client.worlds.maze2d.demo:maze2d_demo"),
    dataset_id="mstt/maze2d-source-v0",
    description="Three-path Maze2D source world, D4RL-style noisy waypoint controller.",
    tracker=lazy("sim_client.worlds.maze2d.control:tracking_action"),
    columns=(Column("Return", "return"), Column("Steps", "steps"), Column("Goal", "goal_rate", "percent")),
    paper=PAPER,
    floors=FLOORS,
    plot_target=lazy("sim_client.worlds.maze2d.plots:plot_target"),
    show_data=lazy("sim_client.worlds.maze2d.plots:show_data"),
    train_presets={"mstt": {}},
)
