"""A maze world's registry entry from its layout: :func:`maze_world` builds the ``World`` (spec,
Gymnasium ids, data, demos, expert, pictures, route bookkeeping, goals other than the task's) from a
:class:`~sim_client.worlds.maze.layout.MazeLayout` alone; a named maze is one call of it.

Cheap to import (numpy only): every callable imports its module on first use.
"""
from __future__ import annotations

from functools import partial
from typing import Any, Callable, Mapping, Optional

import numpy as np

from shared.specs import WorldSpec
from sim_client.worlds.base import Column, World, lazy, register_ids
from sim_client.worlds.maze.layout import GOAL_RADIUS, MazeLayout

LAYOUTS: dict = {}              # world name -> its MazeLayout (the last maze_world built under that name)
MAX_STEP = 0.05                 # PointMaze's top speed: 5 units/s at dt = 0.01 (maze units per step)
ENTRY_POINT = "sim_client.worlds.maze.env:MazeEnv"

# MSTT's settings for the maze worlds (the three-path Maze2D's measurements: docs/method.md).
MSTT_PRESET = {"critic.known_reward": True, "critic.absorb_best_reward": True,
               "plan.n_candidates": 48, "plan.sample_dtype": "auto", "plan.sampler": "ddim"}
# how a maze world's few-step student is trained (the three-path Maze2D's measurement, docs/method.md
# "Few-step student"); a preset adds plan.sampler=distilled and its distill.student_steps
STUDENT_TRAINING = {"distill.pool": 131072, "distill.steps": 12000, "distill.batch": 256}


def layout_of(name: str) -> MazeLayout:
    """The layout of maze world ``name`` (registered and, for ``maze``, configured by ``--map``)."""
    from sim_client.worlds import get_world

    get_world(name)
    if name not in LAYOUTS:
        raise ValueError(f"{name} is not a maze world")
    return LAYOUTS[name]


def d4rl_score(ref_min: float, ref_max: float, episodes) -> dict:
    """D4RL's normalized score of the episodes' returns, ``100 (R - ref_min) / (ref_max - ref_min)``:
    mean, standard deviation and standard error (``World.metrics``, with the task's references)."""
    s = 100.0 * (np.array([e["return"] for e in episodes], dtype=float) - ref_min) / (ref_max - ref_min)
    return {"d4rl_score_mean": float(s.mean()), "d4rl_score_std": float(s.std()),
            "d4rl_score_sem": float(s.std(ddof=1) / np.sqrt(len(s))) if len(s) > 1 else float("nan")}


def maze_spec(layout: MazeLayout, name: str, horizon: int = 32, episode_len: int = 350, gamma: float = 0.99) -> WorldSpec:
    low, high = layout.bounds
    return WorldSpec(name=name, state_dim=4, action_dim=2, skill_slice=(0, 2), horizon=int(horizon),
                     goal=tuple(float(v) for v in layout.goal), goal_radius=GOAL_RADIUS, episode_len=int(episode_len),
                     reward_kind="inside_goal", bounds_low=low, bounds_high=high, max_step=MAX_STEP,
                     gamma=float(gamma), targets=tuple(layout.targets))


def maze_world(layout: MazeLayout, *, name: str, env_ids: Mapping[str, str], title: str = "Maze",
               entry_point: Optional[str] = None, horizon: Optional[int] = None, episode_len: Optional[int] = None,
               gamma: float = 0.99, dataset_id: Optional[str] = None, description: str = "",
               paper: Optional[Mapping] = None, train_presets: Optional[Mapping[str, Mapping[str, Any]]] = None,
               route_names: Optional[Mapping[str, str]] = None, demo_suite: Optional[Callable] = None,
               metrics: Optional[Callable] = None, columns: Optional[tuple] = None,
               configure: Optional[Callable[[str], World]] = None, source: Optional[str] = None) -> World:
    """The ``World`` of a maze. ``env_ids``: variant ("Source" and every target) -> Gymnasium id;
    ``entry_point``: an env class taking ``variant`` alone (default: the generic ``MazeEnv`` with
    the layout as a keyword); ``horizon`` / ``episode_len``: default the map's settings, else 32 / 350;
    ``route_names``: target -> the name its route goes by in pictures and counts."""
    LAYOUTS[name] = layout
    missing = set(layout.variants) - set(env_ids)
    if missing:
        raise ValueError(f"{name}: env_ids lacks {', '.join(sorted(missing))}")
    spec = maze_spec(layout, name, horizon or layout.settings.get("horizon", 32),
                     episode_len or layout.settings.get("episode_len", 350), gamma)
    kwargs = None if entry_point else {"layout": layout.to_dict()}
    floors = {v: int(round(layout.route_length(v) / MAX_STEP)) for v in layout.variants}
    return World(
        spec=spec,
        env_ids=dict(env_ids),
        register=partial(register_ids, dict(env_ids), entry_point or ENTRY_POINT, spec.episode_len, kwargs),
        collect=partial(lazy("sim_client.worlds.maze.collect:collect"), layout, spec),
        obs_builder=partial(lazy("sim_client.worlds.maze.collect:obs_builder"), spec),
        demo=partial(lazy("sim_client.worlds.maze.demo:route_demo"), layout),
        dataset_id=dataset_id or f"mstt/{name}-source-v0",
        description=description or f"{title} source world, D4RL-style noisy waypoint controller.",
        tracker=lazy("sim_client.worlds.maze.control:tracking_action"),
        metrics=metrics,
        columns=columns or (Column("Return", "return"), Column("Steps", "steps"), Column("Goal", "goal_rate", "percent")),
        paper=dict(paper or {}),
        floors=floors,
        plot_target=partial(lazy("sim_client.worlds.maze.plots:plot_target"), layout, title),
        show_data=partial(lazy("sim_client.worlds.maze.plots:show_data"), layout, spec.horizon, dict(route_names or {})),
        train_presets={k: dict(v) for k, v in (train_presets if train_presets is not None else {"mstt": MSTT_PRESET}).items()},
        expert=partial(lazy("sim_client.worlds.maze.expert:expert_episodes"), layout, spec),
        demo_suite=demo_suite if demo_suite is not None else partial(lazy("sim_client.worlds.maze.suite:suite_demos"),
                                                                      layout, spec),
        geometry=partial(lazy("sim_client.worlds.maze.geometry:geometry"), layout, spec),
        sample_goals=partial(lazy("sim_client.worlds.maze.goals:sample_goals"), layout),
        goal_demo=partial(lazy("sim_client.worlds.maze.goals:goal_demo"), layout, spec),
        goal_policy=partial(lazy("sim_client.worlds.maze.goals:goal_policy"), layout, spec),
        configure=configure,
        source=source,
    )
