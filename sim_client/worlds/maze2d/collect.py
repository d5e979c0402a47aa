"""The Maze2D Source dataset, following the D4RL / Minari PointMaze protocol: a waypoint
controller through the cell graph toward a uniformly random goal cell, Gaussian action noise, a
new goal each time the current one is reached, no resets."""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Dict, Tuple

import numpy as np

from sim_client.controllers import pd_action
from sim_client.worlds.maze2d.spec import SPEC as MAZE2D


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


def collect_maze2d(cfg: MazeCollectConfig, progress: bool = True) -> Dict[str, np.ndarray]:
    """Run the noisy waypoint controller in the Maze2D source world.

    Returns ``observations`` (N+1, 4), ``actions`` (N, 2), ``goals`` (N+1, 2) (the controller's
    current goal cell), ``rewards`` (N,) for the task goal (4, 4).
    """
    from tqdm import tqdm

    from sim_client.worlds.maze2d.env import OFFSET, Maze2DEnv, cell_of, free_cells, shortest_path

    rng = np.random.default_rng(cfg.seed)
    env = Maze2DEnv("Source")
    obs, _ = env.reset(seed=cfg.seed)
    cells = free_cells("Source")
    n = cfg.steps
    observations = np.empty((n + 1, 4))
    actions = np.empty((n, 2))
    goals = np.empty((n + 1, 2))
    observations[0] = obs["observation"]

    def new_plan(pos):
        here = tuple(int(v) for v in cell_of(pos))
        goal = here
        while goal == here:
            goal = cells[rng.integers(len(cells))]
        path = shortest_path(here, goal, "Source", rng)[1:]
        wps = np.asarray(path, dtype=float) + rng.uniform(-cfg.waypoint_jitter, cfg.waypoint_jitter, (len(path), 2))
        return np.asarray(goal, dtype=float), wps

    goal, wps = new_plan(obs["observation"][:2])
    wi, since = 0, 0
    sim = env.sim            # step the MuJoCo point directly (same dynamics as Maze2DEnv.step, no wrappers)

    bar = tqdm(total=n, desc="collect maze2d", unit="step", disable=not progress, mininterval=0.5)
    state = observations[0].copy()
    for t in range(n):
        pos, vel = state[:2], state[2:]
        while wi < len(wps) - 1 and np.linalg.norm(wps[wi] - pos) < cfg.switch_radius:
            wi += 1
        a = pd_action(pos, vel, wps[wi], cfg.p_gain, cfg.d_gain) + rng.normal(0.0, cfg.action_noise, 2)
        a = np.clip(a, -1.0, 1.0)
        p_obs = sim.step(a)[0]
        state = p_obs.copy()
        state[:2] += OFFSET
        actions[t] = a
        observations[t + 1] = state
        goals[t] = goal
        since += 1
        if (wi == len(wps) - 1 and np.linalg.norm(wps[-1] - state[:2]) < cfg.goal_radius) or since > cfg.stuck_steps:
            goal, wps = new_plan(state[:2])
            wi, since = 0, 0
        if t % 2000 == 1999:
            bar.update(2000)
    bar.update(n - bar.n)
    bar.close()
    goals[n] = goal
    env.close()
    rewards = MAZE2D.reward(observations[1:, :2])
    return {"observations": observations, "actions": actions, "goals": goals, "rewards": rewards}


def collect(steps: int = 200_000, seed: int = 0, progress: bool = True) -> Tuple[Dict[str, np.ndarray], dict]:
    """The ``sim-client collect`` stream and its metadata."""
    cfg = MazeCollectConfig(steps=steps, seed=seed)
    stream = collect_maze2d(cfg, progress=progress)
    meta = {"world": "maze2d", "variant": "Source", "seed": seed, "controller": "noisy-waypoint-pd",
            "controller_settings": asdict(cfg), "chunk": cfg.chunk}
    return stream, meta


def obs_builder(stream, sl) -> dict:
    obs = stream["observations"][sl]
    return {"observation": obs.astype(np.float64), "achieved_goal": obs[:, :2].astype(np.float64),
            "desired_goal": np.broadcast_to(np.asarray(MAZE2D.goal), (len(obs), 2)).copy()}
