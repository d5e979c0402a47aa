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


# Scripted experts in the target worlds (action-labelled target data for BC_ta and DARA):
# env -> "module:function(variant, episodes, seed, progress) -> [episode streams]". To become the
# optional ``World.expert`` field when the worlds move into their folders (house issue #10).
EXPERTS = {"maze2d": "sim_client.worlds.maze2d_expert:expert_episodes"}


def get_expert(env: str):
    import importlib

    if env not in EXPERTS:
        raise ValueError(f"no scripted expert for {env!r}; experts exist for {', '.join(EXPERTS)}")
    mod, _, attr = EXPERTS[env].partition(":")
    return getattr(importlib.import_module(mod), attr)
