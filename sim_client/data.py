"""Offline data collection (source worlds only) and the Minari writer.

The collectors follow the D4RL / Minari PointMaze protocol: a waypoint controller through the
cell graph toward a uniformly random goal cell, Gaussian action noise, a new goal each time the
current one is reached, no resets. The stream is cut into fixed-length chunks only because
Minari stores episodes; the chunks are contiguous (chunk k+1 starts where chunk k ended).
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Dict

import numpy as np

from sim_client.controllers import pd_action

from shared.dataset import DATASET_META  # noqa: E402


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

    from shared.specs import MAZE2D
    from sim_client.worlds.maze2d import OFFSET, Maze2DEnv, cell_of, free_cells, shortest_path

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


def _hash_arrays(arrays: Dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(k.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write_minari(out: Path, dataset_id: str, env_id: str, stream: Dict[str, np.ndarray],
                 obs_builder: Callable[[Dict[str, np.ndarray], slice], dict], chunk: int,
                 meta: dict, description: str) -> Path:
    """Store a contiguous stream as a Minari dataset under ``out`` (written to a temp dir, then moved).

    ``obs_builder(stream, sl)`` returns the Gymnasium dict observation for rows ``sl`` of the stream.
    Also writes ``out/mstt_dataset.json`` with the metadata and a content hash.
    """
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    out = Path(out).resolve()          # Minari resolves its own paths: a relative one would nest
    n = len(stream["actions"])
    buffers = []
    for k, start in enumerate(range(0, n, chunk)):
        stop = min(start + chunk, n)
        buffers.append(EpisodeBuffer(
            id=k,
            observations=obs_builder(stream, slice(start, stop + 1)),
            actions=stream["actions"][start:stop].astype(np.float32),
            rewards=stream["rewards"][start:stop].astype(np.float64),
            terminations=np.zeros(stop - start, dtype=bool),
            truncations=np.r_[np.zeros(stop - start - 1, dtype=bool), True],
            infos={},
        ))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-dataset-", dir=out.parent))
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(tmp)
    try:
        env = gym.make(env_id)
        minari.create_dataset_from_buffers(
            dataset_id=dataset_id, buffer=buffers, env=env, algorithm_name=meta.get("controller", "scripted"),
            author="mstt", description=description,
        )
        env.close()
        meta = dict(meta, dataset_id=dataset_id, n_steps=int(n), n_episodes=len(buffers),
                    content_sha256=_hash_arrays({k: stream[k] for k in ("observations", "actions")}))
        (tmp / DATASET_META).write_text(json.dumps(meta, indent=2))
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return out


def maze_obs_builder(stream, sl) -> dict:
    obs = stream["observations"][sl]
    return {"observation": obs.astype(np.float64), "achieved_goal": obs[:, :2].astype(np.float64),
            "desired_goal": np.broadcast_to(np.asarray([4.0, 4.0]), (len(obs), 2)).copy()}


def collect_to_minari(env: str, out: Path, steps: int, seed: int, progress: bool = True) -> dict:
    """The ``sim-client collect`` job. Returns the metadata written (with the collection time)."""
    t0 = time.perf_counter()
    if env == "maze2d":
        cfg = MazeCollectConfig(steps=steps, seed=seed)
        stream = collect_maze2d(cfg, progress=progress)
        t_collect = time.perf_counter() - t0
        meta = {"world": "maze2d", "variant": "Source", "seed": seed, "controller": "noisy-waypoint-pd",
                "controller_settings": asdict(cfg), "collect_seconds": round(t_collect, 3)}
        write_minari(out, "mstt/maze2d-source-v0", "mstt/Maze2D-Source-v0", stream, maze_obs_builder,
                     cfg.chunk, meta, "Three-path Maze2D source world, D4RL-style noisy waypoint controller.")
    elif env == "fetch":
        from sim_client.worlds import fetch as fetch_world

        stream, meta = fetch_world.collect(steps=steps, seed=seed, progress=progress)
        meta["collect_seconds"] = round(time.perf_counter() - t0, 3)
        write_minari(out, "mstt/fetch-source-v0", "mstt/FetchReachBox-Source-v0", stream,
                     fetch_world.obs_builder, meta.get("chunk", 5000), meta,
                     "FetchReach source world (no box), scripted reaching toward random goals.")
    else:
        raise ValueError(f"unknown env {env!r}")
    meta = json.loads((Path(out) / DATASET_META).read_text())
    meta["total_seconds"] = round(time.perf_counter() - t0, 3)
    return meta
