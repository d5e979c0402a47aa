"""What a world is: one ``World`` entry, defined in ``sim_client/worlds/<name>/`` and named in the
registry (``sim_client/worlds/__init__.py``). Generic code (runner, data, demos, evaluate, cli,
main_job) asks the registry for the entry and never names a world.

The data interface between a world and every method (shapes):

- an env observation: a dict whose ``"observation"`` is the state (goal-conditioned worlds) or the
  state itself, e.g. an image world's (64, 64, 3) uint8 frame (:func:`state_of` reads either);
- a collected stream: ``observations`` (N+1, state_dim), ``actions`` (N, action_dim) in [-1, 1],
  ``rewards`` (N,), contiguous (row k+1 follows row k), plus any extra arrays the world keeps;
- a demo: (T, skill_dim) positions (observation-only), T >= 2;
- a plan (from any planner): ``observations`` (H, state_dim), ``actions`` (H, action_dim), ``token``,
  ``q``, ``n_feasible``, ``fallback``, ``diagnostics``;
- an episode record (``sim_client.runner.run_episode``): states, actions, rewards, options, tokens, ...

A world's geometry (``World.geometry(variant) -> dict``) is plain JSON-able data that the studio
(``sim-client studio``), the episode videos (``sim-client eval --video``) and any other drawing code
read instead of knowing a world. Coordinates are the world's *position* coordinates (``dims``)::

    {"dims": ["x", "y"],                              names of the position coordinates
     "position": {"from": "state", "index": [0, 1]}   the position is these entries of the state (an
                | {"from": "info", "key": "pos"},     option's planned observations give its path the
                                                      same way), or an ``info`` entry the runner records
                                                      per step (``info_keys``; options are then not drawn)
     "demo": "positions" | "path",                    a drawn path is the demo itself, or the world turns
                                                      it into its demo (``World.demo_from_path``)
     "views": [{"name", "title", "axes": [i, j],      each view draws position dims i (to the right) and
                "bounds": [xmin, ymin, xmax, ymax]}], j (upward) inside these bounds
     "shapes": [{"kind": "box", "role", "low": [...], "high": [...], "label"?}, ...],
                                                      in every position dim (a view draws its two axes);
                                                      roles: wall, blocked, forbidden, table, workspace,
                                                      room, door, box
     "start": [...], "goal": [...], "goal_radius": r,
     "draw_low": [...], "draw_high": [...]}           where the points of a drawn demo must lie
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Dict, Mapping, Optional, Sequence, Tuple

from shared.specs import WorldSpec


@dataclass(frozen=True)
class Column:
    """One column of a world's results table: ``key`` of the summary (``<key>_mean``/``_std`` or a rate)."""
    title: str
    key: str
    kind: str = "mean_std"          # "mean_std" (key_mean ± key_std) or "percent" (key as a share)


@dataclass(frozen=True)
class World:
    spec: WorldSpec
    env_ids: Mapping[str, str]                     # "Source" and every target -> registered Gymnasium id
    register: Callable[[], None]                   # registers env_ids with Gymnasium (idempotent)
    collect: Callable[..., Tuple[dict, dict]]      # collect(steps, seed, progress) -> (stream, meta)
    obs_builder: Callable[[dict, slice], dict]     # Minari dict observation for rows ``sl`` of a stream
    demo: Callable[..., Any]                       # demo(target, seed=0) -> (T, skill_dim) built-in demo
    dataset_id: str                                # Minari dataset id written by ``sim-client collect``
    description: str = ""
    tracker: Optional[Callable] = None             # f(state, plan, h) -> action, for execution "track"
    metrics: Optional[Callable[[Sequence[dict]], dict]] = None   # extra summary entries from episodes
    columns: Tuple[Column, ...] = (Column("Return", "return"), Column("Steps", "steps"), Column("Goal", "goal_rate", "percent"))
    paper: Mapping[str, Mapping[str, Mapping[str, str]]] = field(default_factory=dict)  # method -> target -> column title -> figure
    floors: Mapping[str, int] = field(default_factory=dict)      # variant -> physical floor of Steps
    plot_target: Optional[Callable] = None         # plot_target(target, demo, episodes, out_png)
    show_data: Optional[Callable] = None           # show_data(observations, out_png) -> dict for the CLI
    train_presets: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)  # method -> {"section.field": value}
    # worlds whose demos are not position files (image worlds): their own demo file I/O
    load_demo: Optional[Callable[[Any], Any]] = None     # load_demo(path) -> (T, skill_dim) demo
    save_demo: Optional[Callable[[Any, Any], Any]] = None  # save_demo(path, demo) -> path written
    info_keys: Tuple[str, ...] = ()                # ``info`` entries the runner records per step (rec["info"][k])
    # worlds whose dynamics are deterministic: repeat_action(rng) -> an action. At a decision whose
    # observation is exactly that of an earlier decision of the episode (a deterministic planner would
    # go round the same cycle again), the runner takes this action first, then the rest of the plan
    # (``run_episode(loop_break=...)``; None: no such rule)
    repeat_action: Optional[Callable] = None
    expert: Optional[Callable] = None              # expert(target, episodes, seed, progress) -> [episode streams]
                                                   # (action-labelled target data: sim-client collect --expert)
    demo_suite: Optional[Callable] = None          # demo_suite(seed) -> [sim_client.demos.SuiteDemo] (benchmarks/demo_suite.py)
    geometry: Optional[Callable[[str], dict]] = None   # geometry(variant) -> plain data (the schema above)
    # worlds whose demo is not the drawn positions (geometry "demo": "path", e.g. image worlds):
    demo_from_path: Optional[Callable] = None      # demo_from_path(target, points (T, len(dims))) -> (demo, positions seen)
    # Goals other than the task's (``sim-client eval --goal / --goals``, a planner whose info says
    # takes_goal); goals are in the spec's goal coordinates (``WorldSpec.goal_dims``, ``goal_bounds``) and
    # an episode's goal is set by ``reset(options={"goal": g})``:
    sample_goals: Optional[Callable] = None        # sample_goals(target, k, seed) -> (k, goal_dim) valid goals, spread
    goal_demo: Optional[Callable] = None           # goal_demo(target, goal, seed) -> (T, skill_dim) a demo driven to goal
    goal_policy: Optional[Callable] = None         # goal_policy(target, goal) -> (obs -> action), the route-knowing
                                                   # expert to goal for one episode (the reference of the goal table)
    # worlds built from a user's description (a maze's map): configure(source) -> the World for
    # ``--map SOURCE`` (a file, a named layout or the text itself); ``source`` is what a configured
    # world was built from, so worker processes and datasets can build it again
    configure: Optional[Callable[[str], "World"]] = None
    source: Optional[str] = None

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def targets(self) -> Tuple[str, ...]:
        return tuple(self.spec.targets)

    def env_id(self, variant: str) -> str:
        try:
            return self.env_ids[variant]
        except KeyError:
            raise ValueError(f"unknown {self.name} variant {variant!r}; choose from {', '.join(self.env_ids)}") from None

    def check_target(self, target: str) -> str:
        if target not in self.spec.targets:
            raise ValueError(f"unknown target {target!r} for {self.name}; choose from {', '.join(self.spec.targets)}")
        return target


def state_of(obs):
    """The state in an env's observation: ``obs["observation"]`` of a goal-conditioned dict
    observation (Maze2D, FetchReach), else the observation itself (an image world's frame)."""
    return obs["observation"] if isinstance(obs, Mapping) else obs


def import_gymnasium_robotics():
    """``import gymnasium_robotics``, without the notice its releases 1.2.1-1.4.2 print to stderr
    on every import (through ``farama_notifications``) about the Adroit hand envs' rewards. The
    worlds here use PointMaze and FetchReach only, so that notice is answered here, once, by
    dropping the entry for the installed release before the first import."""
    import importlib
    import sys

    if "gymnasium_robotics" not in sys.modules:
        try:
            from importlib.metadata import version

            import farama_notifications

            notes = farama_notifications.notifications.get("gymnasium_robotics", {})
            msg = notes.get(version("gymnasium-robotics"), "")
            if "Adroit" in msg:
                notes.pop(version("gymnasium-robotics"))
        except Exception:          # no notifications package, or another release: nothing to answer
            pass
    return importlib.import_module("gymnasium_robotics")


def lazy(entry: str) -> Callable:
    """``"package.module:function"`` -> a callable that imports the module on first call, so a world's
    entry (and the registry) stays cheap to import: no simulator is loaded until it is used."""
    mod, _, attr = entry.partition(":")
    cache: Dict[str, Callable] = {}

    def call(*args, **kwargs):
        if "f" not in cache:
            import importlib

            cache["f"] = getattr(importlib.import_module(mod), attr)
        return cache["f"](*args, **kwargs)

    call.__name__ = attr
    call.__qualname__ = attr
    call.__doc__ = f"Lazily imported {entry}."
    return call


def register_ids(env_ids: Mapping[str, str], entry_point: str, max_episode_steps: int,
                 kwargs: Optional[Mapping[str, Any]] = None) -> None:
    """Register ``variant -> id`` with Gymnasium (string entry point, ``variant`` and ``kwargs`` as
    keywords); idempotent. An id already registered with other keywords or length (a world
    configured again, e.g. another map) is registered anew."""
    import gymnasium as gym

    for variant, env_id in env_ids.items():
        kw = {**dict(kwargs or {}), "variant": variant}
        old = gym.registry.get(env_id)
        if old is not None and (old.kwargs != kw or old.max_episode_steps != max_episode_steps
                                or old.entry_point != entry_point):
            del gym.registry[env_id]
            old = None
        if old is None:
            gym.register(id=env_id, entry_point=entry_point, kwargs=kw, max_episode_steps=max_episode_steps)
