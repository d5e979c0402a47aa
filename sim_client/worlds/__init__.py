"""Worlds: registered Gymnasium ids (registered on import of ``sim_client``)."""
from __future__ import annotations

import gymnasium as gym

from shared.specs import MAZE2D

MAZE2D_IDS = {v: f"mstt/Maze2D-{v}-v0" for v in ("Source", "T1", "T2", "T3")}
FETCH_IDS = {v: f"mstt/FetchReachBox-{v}-v0" for v in ("Source", "Target")}


def register_all() -> None:
    for variant, env_id in MAZE2D_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="sim_client.worlds.maze2d:Maze2DEnv",
                         kwargs={"variant": variant}, max_episode_steps=MAZE2D.episode_len)
    try:
        from sim_client.worlds import fetch  # noqa: F401  (registers the FetchReach worlds when present)
    except ImportError:
        pass
