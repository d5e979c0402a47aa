"""The FetchReach Source dataset: a noisy P controller toward random goals over the workspace."""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Dict, Optional, Tuple

import numpy as np

from sim_client.worlds.fetch.control import reach_action
from sim_client.worlds.fetch.env import (GOAL, WORKSPACE_HIGH, WORKSPACE_LOW, FetchReachBoxEnv, in_box)
from sim_client.worlds.fetch.spec import SPEC as FETCH


@dataclass
class FetchCollectConfig:
    steps: int = 200_000
    seed: int = 0
    p_gain: float = 10.0          # reach_action gain: full speed until 0.1 m from the goal
    action_noise: float = 0.3     # sigma of the Gaussian added to a[:3], then clipped to [-1, 1]
    # Goals are uniform over the workspace grown by ``goal_margin`` on every side (the floor kept at
    # ``goal_z_min``, just above where the fingers touch the table), and count as reached within
    # ``reach_radius``. Task-agnostic: with margin 0 and radius 0.05 the workspace's corners and
    # faces are thinly covered (a goal is dropped 5 cm before the controller gets there); the
    # margin and the small radius make the data reach the workspace's edges (docs/fetch.md).
    goal_margin: float = 0.05
    goal_z_min: float = 0.42
    reach_radius: float = 0.02    # a goal counts as reached within this distance
    stuck_steps: int = 100        # draw a new goal after this many steps without reaching one
    chunk: int = 5000             # steps per stored Minari episode


def goal_box(cfg: FetchCollectConfig) -> Tuple[np.ndarray, np.ndarray]:
    """The box the collector draws its goals from: the workspace grown by ``goal_margin``, floor
    at least ``goal_z_min``. ``goal_margin=0, goal_z_min=0, reach_radius=0.05`` is the first
    collector (workspace goals)."""
    low, high = WORKSPACE_LOW - cfg.goal_margin, WORKSPACE_HIGH + cfg.goal_margin
    low = low.copy()
    low[2] = max(low[2], cfg.goal_z_min)
    return low, high


def collect(steps: int = 200_000, seed: int = 0, progress: bool = True,
            cfg: Optional[FetchCollectConfig] = None) -> Tuple[Dict[str, np.ndarray], dict]:
    """The Source dataset: a noisy P controller toward uniformly random goals in the workspace
    (grown by ``cfg.goal_margin``), a new goal each time one is reached, no resets (starts from
    one Source reset).

    Returns the stream (``observations`` (N+1, 10), ``actions`` (N, 4), ``goals`` (N+1, 3),
    ``rewards`` (N,) for the task goal) and its metadata.
    """
    from tqdm import tqdm

    cfg = cfg or FetchCollectConfig()
    cfg.steps, cfg.seed = int(steps), int(seed)
    rng = np.random.default_rng(cfg.seed)
    env = FetchReachBoxEnv("Source")
    obs, _ = env.reset(seed=cfg.seed)
    sim = env.sim
    n = cfg.steps
    observations = np.empty((n + 1, FETCH.state_dim))
    actions = np.zeros((n, FETCH.action_dim))
    goals = np.empty((n + 1, 3))
    observations[0] = obs["observation"]
    goal_low, goal_high = goal_box(cfg)
    new_goal = lambda: rng.uniform(goal_low, goal_high)  # noqa: E731
    goal, since, n_goals, n_reached = new_goal(), 0, 1, 0
    state = observations[0]
    t0 = time.perf_counter()
    bar = tqdm(total=n, desc="collect fetch", unit="step", disable=not progress, mininterval=0.5)
    for t in range(n):
        a = reach_action(state[:3], goal, cfg.p_gain)
        a[:3] = np.clip(a[:3] + rng.normal(0.0, cfg.action_noise, 3), -1.0, 1.0)
        state = sim.step(a)
        actions[t] = a
        observations[t + 1] = state
        goals[t] = goal
        since += 1
        reached = np.linalg.norm(state[:3] - goal) < cfg.reach_radius
        n_reached += int(reached)
        if reached or since >= cfg.stuck_steps:
            goal, since, n_goals = new_goal(), 0, n_goals + 1
        if t % 2000 == 1999:
            bar.update(2000)
    bar.update(n - bar.n)
    bar.close()
    goals[n] = goal
    sim_seconds = time.perf_counter() - t0
    env.close()
    rewards = FETCH.reward(observations[1:, :3])
    pos = observations[:, :3]
    meta = {"world": "fetch", "variant": "Source", "seed": cfg.seed, "controller": "noisy-p-reach",
            "controller_settings": asdict(cfg), "chunk": cfg.chunk,
            "start": env.start_position.round(5).tolist(), "goal": GOAL.tolist(),
            "workspace": [WORKSPACE_LOW.tolist(), WORKSPACE_HIGH.tolist()],
            "goals_drawn": int(n_goals), "goals_reached": int(n_reached),
            "goal_box": [v.round(4).tolist() for v in goal_box(cfg)],
            "frac_in_box_region": float(in_box(pos).mean()),
            "sim_seconds": round(sim_seconds, 3)}
    return {"observations": observations, "actions": actions, "goals": goals, "rewards": rewards}, meta


def obs_builder(stream: Dict[str, np.ndarray], sl: slice) -> dict:
    obs = stream["observations"][sl].astype(np.float64)
    return {"observation": obs, "achieved_goal": obs[:, :3].copy(),
            "desired_goal": np.broadcast_to(GOAL, (len(obs), 3)).copy()}
