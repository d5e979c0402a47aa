"""Offline data for VisualNav: the grid-A* shortest-path follower toward random goals, with action
noise, in the Source world (the stand-in for Habitat's shortest-path planner in the paper's
appendix B). No resets: a new random goal each time one is reached (or after ``stuck_steps``).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Dict, Tuple

import numpy as np

from sim_client.worlds.visualnav import layout as L


@dataclass
class CollectConfig:
    steps: int = 5000
    seed: int = 0
    p_random: float = 0.15       # probability of replacing the follower's action by a uniform random one
    goal_tol: float = 0.35       # a random goal counts as reached within this distance
    stuck_steps: int = 120       # give up on a goal after this many steps
    p_bump: float = 0.0          # at a new goal, with this probability first drive straight ahead into
                                 # whatever is in front (wall, door frame, box) and keep pushing
    bump_hold: int = 3           # ... for 1..bump_hold more forward steps; then the follower leaves it
    bump_max: int = 40           # a bump gives up after this many steps
    clearances: tuple = (0.45,)  # the planner's clearance from walls, drawn per goal from these (m); the
                                 # demo's is 0.45; smaller ones drive closer to walls and door frames
    chunk: int = 1000            # steps per stored Minari episode (contiguous chunks)


def collect(steps: int = 5000, seed: int = 0, progress: bool = True, **overrides) -> Tuple[Dict[str, np.ndarray], dict]:
    """Returns the stream (``observations`` (N+1, 12288) uint8, ``actions`` (N, 3) one-hot,
    ``rewards`` (N,), ``positions`` (N+1, 2), ``headings`` (N+1,)) and its metadata."""
    from tqdm import tqdm

    from sim_client.worlds.visualnav.env import VisualNavEnv, one_hot

    cfg = CollectConfig(steps=steps, seed=seed, **overrides)
    rng = np.random.default_rng(cfg.seed)
    grids = [L.Grid("Source", clearance=float(c)) for c in cfg.clearances]
    goals_pool = L.Grid("Source").free_points()
    env = VisualNavEnv("Source", max_episode_steps=10 ** 9)
    obs, info = env.reset(seed=cfg.seed)
    n = cfg.steps
    observations = np.empty((n + 1, obs.size), np.uint8)         # the stream keeps frames flat (state_dim)
    actions = np.zeros((n, 3), np.float32)
    positions = np.empty((n + 1, 2))
    headings = np.empty(n + 1)
    observations[0], positions[0], headings[0] = obs.reshape(-1), info["pos"], info["dir"]

    def new_goal(pos):
        while True:
            g = goals_pool[rng.integers(len(goals_pool))]
            if np.linalg.norm(g - pos) > 1.5:
                grid = grids[rng.integers(len(grids))] if len(grids) > 1 else grids[0]   # (no draw: same stream)
                path = L.astar(grid, pos, g)
                if path is not None:
                    return g, L.Follower(path)

    goal, follower = new_goal(positions[0])
    since, n_goals, n_bumps = 0, 0, 0
    # a bump: drive forward until blocked, push ``hold`` more times (contact states and the
    # follower's way out of them are otherwise missing: it keeps 0.45 m from every wall)
    bump, hold = 0, 0
    bar = tqdm(total=n, desc="collect visualnav", unit="step", disable=not progress, mininterval=0.5)
    for t in range(n):
        x, z, d = env.pose()
        a = 2 if bump else follower.act((x, z), d)
        if rng.random() < cfg.p_random:
            a = int(rng.integers(3))
        obs, _, _, _, info = env.step(a)
        actions[t] = one_hot(a)
        observations[t + 1], positions[t + 1], headings[t + 1] = obs.reshape(-1), info["pos"], info["dir"]
        if bump:
            bump += 1
            blocked = a == 2 and np.linalg.norm(info["pos"] - positions[t]) < 1e-4
            hold -= int(blocked)
            if hold <= 0 or bump > cfg.bump_max:
                bump = 0
                goal, follower = new_goal(info["pos"])      # the path starts where the agent is
            continue
        since += 1
        if np.linalg.norm(info["pos"] - goal) < cfg.goal_tol or since > cfg.stuck_steps:
            n_goals += int(since <= cfg.stuck_steps)
            if cfg.p_bump > 0 and rng.random() < cfg.p_bump:      # (p_bump = 0 draws nothing: same stream)
                bump, hold = 1, int(rng.integers(1, cfg.bump_hold + 1))
                n_bumps += 1
            else:
                goal, follower = new_goal(info["pos"])
            since = 0
        if t % 250 == 249:
            bar.update(250)
    bar.update(n - bar.n)
    bar.close()
    env.close()
    rewards = (np.linalg.norm(positions[1:] - np.asarray(L.GOAL), axis=1) <= L.GOAL_RADIUS).astype(np.float64)
    stream = {"observations": observations, "actions": actions, "rewards": rewards,
              "positions": positions, "headings": headings}
    meta = {"world": "visualnav", "variant": "Source", "seed": seed, "controller": "grid-astar-turn-then-forward",
            "controller_settings": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()}, "chunk": cfg.chunk, "goals_reached": n_goals, "bumps": n_bumps,
            "reward_steps": int(rewards.sum()),
            # poses for plots and diagnostics only (the method never reads them)
            "poses": np.round(np.c_[positions, headings], 4).tolist()}
    return stream, meta


def obs_builder(stream, sl) -> np.ndarray:
    """Rows ``sl`` of the stream as the env's observations, (n, 64, 64, 3) uint8 frames."""
    from sim_client.worlds.visualnav.env import OBS_SHAPE

    rows = np.ascontiguousarray(stream["observations"][sl], dtype=np.uint8)
    return rows.reshape((len(rows),) + OBS_SHAPE)
