"""The three-path Maze2D (PointMaze underneath): Source has all three routes open, T1/T2/T3 each
leave one open. A maze world on its own map (``spec.py``); everything else comes from the maze
worlds' shared code (``sim_client/worlds/maze/``)."""
from __future__ import annotations

from sim_client.worlds.base import lazy
from sim_client.worlds.maze.world import STUDENT_TRAINING, maze_world
from sim_client.worlds.maze2d.spec import LAYOUT, OPEN_ROUTE, SPEC

ENV_IDS = {v: f"mstt/Maze2D-{v}-v0" for v in ("Source",) + SPEC.targets}

# The paper's Table 1 (every method), for the tables printed beside ours.
def _t1(rows):
    return {t: dict(zip(("Return", "Steps", "Goal"), v)) for t, v in rows.items()}


PAPER = {
    "bc": _t1({"T1": ("0.0±0.0", "350.0±0.0", "0%"), "T2": ("0.19±1.89", "349.8±1.98", "1%"),
               "T3": ("8.44±12.84", "310.85±57.89", "32%"), "Average": ("2.87", "336.88", "11%")}),
    "diffuser": _t1({"T1": ("83.5±50.78", "280.65±42.17", "73%"), "T2": ("15.86±39.31", "336.7±32.96", "14%"),
                     "T3": ("0.0±0.0", "350.0±0.0", "0%"), "Average": ("33.12", "322.45", "29%")}),
    "diffuser_t": _t1({"T1": ("107.36±27.41", "162.84±27.02", "99%"), "T2": ("36.05±42.49", "298.54±66.76", "44%"),
                       "T3": ("27.94±22.04", "259.44±63.34", "73%"), "Average": ("57.11", "240.27", "72%")}),
    "bc_ta": _t1({"T1": ("57.76±18.24", "157.49±15.61", "99%"), "T2": ("19.32±7.11", "187.37±57.37", "93%"),
                  "T3": ("22.94±21.73", "280.29±64.85", "54%"), "Average": ("33.34", "208.38", "82%")}),
    "dara": _t1({"T1": ("39.13±31.93", "310.87±31.93", "65%"), "T2": ("63.67±22.20", "286.33±22.20", "93%"),
                 "T3": ("61.83±37.60", "288.17±37.60", "78%"), "Average": ("54.87", "295.12", "78.66%")}),
    "mstt": _t1({"T1": ("163.97±67.11", "186.92±66.85", "89%"), "T2": ("145.51±50.93", "211.01±46.74", "95%"),
                 "T3": ("111.59±34.74", "249.33±35.02", "99%"), "Average": ("140.35", "215.75", "94.33%")}),
}

# Diffuser on this world: its Maze2D controller a = (plan[t+1][:2] - pos) + (plan[t+1][2:] - vel)
# in the maze worlds' tracker (maze/control.py), and (vx, vy) = d(x, y)/dt for the observation-only demo of
# Diffuser_t; a horizon of 192 steps (it covers the source data's start-to-goal transits), 32 knots;
# a U-Net of dims 32·(1, 2, 2) with the fused Adam, sized for a 10-minute budget on one core.
# The measurements behind each choice: docs/baselines.md ("The methods as built", "Results").
DIFFUSER_PRESET = {"diffuser.tracking": '{"kp": 1.0, "kd": 10.0, "feedforward": false}',
                   "diffuser.velocity_dims": [2, 3], "diffuser.horizon": 192, "diffuser.stride": 6,
                   "diffuser.dim_mults": [1, 2, 2], "diffuser.steps": 14000, "diffuser.fused_adam": True}

WORLD = maze_world(
    LAYOUT, name="maze2d", env_ids=ENV_IDS, title="Maze2D",
    entry_point="sim_client.worlds.maze2d.env:Maze2DEnv",
    horizon=SPEC.horizon, episode_len=SPEC.episode_len,
    dataset_id="mstt/maze2d-source-v0",
    description="Three-path Maze2D source world, D4RL-style noisy waypoint controller.",
    paper=PAPER,
    # known reward with absorption: with stay tokens in the mask (the planner's default) an option
    # that ends in the goal may stay there, and Q counts the option's own rewards exactly; 48
    # candidates, the diffuser's network in bfloat16 where the CPU runs it fast
    # (plan.sample_dtype=auto), sampled in one step by the diffuser's distilled student of its 16-step
    # DDIM chain (plan.sampler=distilled); the critic is goal-conditioned, Q(s, o, m, g): one set of
    # weights for every goal (critic.goal_conditioned). What each setting measured: docs/method.md
    # ("Demo robustness", "Speed of one decision", "Few-step student"), docs/goals.md.
    train_presets={"mstt": {"critic.known_reward": True, "critic.absorb_best_reward": True,
                            "critic.goal_conditioned": True,
                            "plan.n_candidates": 48, "plan.sample_dtype": "auto", "plan.sampler": "distilled",
                            "distill.student_steps": 1, **STUDENT_TRAINING},
                   "diffuser": DIFFUSER_PRESET},
    route_names=OPEN_ROUTE,
    demo_suite=lazy("sim_client.worlds.maze2d.suite:suite_demos"),
)
