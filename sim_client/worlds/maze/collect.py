"""A maze world's Source dataset, following the D4RL / Minari PointMaze protocol: the BFS/waypoint
controller toward uniformly random goal cells (:class:`~sim_client.worlds.maze.controller.RandomGoalDriver`),
Gaussian action noise, a new goal each time the current one is reached, no resets."""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Dict, Tuple

import numpy as np

from shared.specs import WorldSpec
from sim_client.worlds.maze.layout import MazeLayout


@dataclass
class MazeCollectConfig:
    steps: int = 200_000
    seed: int = 0
    action_noise: float = 0.5        # sigma of the Gaussian added to the PD action, then clipped to [-1, 1]
    p_gain: float = 10.0
    d_gain: float = -1.0
    waypoint_jitter: float = 0.2     # uniform jitter of each waypoint around its cell centre
    switch_radius: float = 0.25      # advance to the next waypoint within this distance
    goal_radius: float = 0.3         # the goal cell counts as reached within this distance of its waypoint
    stuck_steps: int = 600           # re-plan toward a new goal after this many steps without reaching one
    chunk: int = 5000                # steps per stored Minari episode


def collect_maze(layout: MazeLayout, spec: WorldSpec, cfg: MazeCollectConfig, progress: bool = True) -> Dict[str, np.ndarray]:
    """Run the noisy waypoint controller in the layout's Source world.

    Returns ``observations`` (N+1, 4), ``actions`` (N, 2), ``goals`` (N+1, 2) (the controller's
    current goal cell), ``rewards`` (N,) for the task goal.
    """
    from tqdm import tqdm

    from sim_client.worlds.maze.controller import RandomGoalDriver, RandomGoalSettings
    from sim_client.worlds.maze.env import MazeEnv

    rng = np.random.default_rng(cfg.seed)
    env = MazeEnv(layout, "Source")
    obs, _ = env.reset(seed=cfg.seed)
    n = cfg.steps
    observations = np.empty((n + 1, 4))
    actions = np.empty((n, 2))
    goals = np.empty((n + 1, 2))
    observations[0] = obs["observation"]
    settings = RandomGoalSettings(**{k: v for k, v in asdict(cfg).items() if k in RandomGoalSettings.__dataclass_fields__})
    driver = RandomGoalDriver(layout, settings, rng)
    driver.new_goal(obs["observation"][:2])

    bar = tqdm(total=n, desc=f"collect {spec.name}", unit="step", disable=not progress, mininterval=0.5)
    state = observations[0].copy()
    for t in range(n):
        a = driver.act(state[:2], state[2:])
        state = env.sim_step(a)       # the MuJoCo point directly (same dynamics as env.step, no wrappers)
        actions[t] = a
        observations[t + 1] = state
        goals[t] = driver.goal
        driver.observe(state[:2])
        if t % 2000 == 1999:
            bar.update(2000)
    bar.update(n - bar.n)
    bar.close()
    goals[n] = driver.goal
    env.close()
    rewards = spec.reward(observations[1:, :2])
    return {"observations": observations, "actions": actions, "goals": goals, "rewards": rewards}


def collect(layout: MazeLayout, spec: WorldSpec, steps: int = 200_000, seed: int = 0,
            progress: bool = True) -> Tuple[Dict[str, np.ndarray], dict]:
    """The ``sim-client collect`` stream and its metadata (the map travels in it)."""
    cfg = MazeCollectConfig(steps=steps, seed=seed)
    stream = collect_maze(layout, spec, cfg, progress=progress)
    meta = {"world": spec.name, "variant": "Source", "seed": seed, "controller": "noisy-waypoint-pd",
            "controller_settings": asdict(cfg), "chunk": cfg.chunk, "map": layout.to_text()}
    return stream, meta


def obs_builder(spec: WorldSpec, stream, sl) -> dict:
    obs = stream["observations"][sl]
    return {"observation": obs.astype(np.float64), "achieved_goal": obs[:, :2].astype(np.float64),
            "desired_goal": np.broadcast_to(np.asarray(spec.goal), (len(obs), 2)).copy()}
