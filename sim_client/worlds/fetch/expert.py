"""A scripted expert in the FetchReach target world: action-labelled target data for BC_ta and DARA.

The route follower of the built-in demo (straight legs along ``SAFE_ROUTE``, around the box's near
side, the goal held at the end) from the reset position for the whole episode, with Gaussian noise
(sigma 0.1) on the three position actions so the data is not one line."""
from __future__ import annotations

from typing import Dict, List

import numpy as np


def expert_episodes(variant: str, episodes: int, seed: int = 0, action_noise: float = 0.1,
                    progress: bool = True) -> List[Dict[str, np.ndarray]]:
    from tqdm import tqdm

    from sim_client.worlds.fetch.control import RouteFollower
    from sim_client.worlds.fetch.env import SAFE_ROUTE, FetchReachBoxEnv
    from sim_client.worlds.fetch.spec import SPEC

    if variant not in SPEC.targets:
        raise ValueError(f"no FetchReach expert for {variant!r}; choose one of {', '.join(SPEC.targets)}")
    rng = np.random.default_rng(seed)
    env = FetchReachBoxEnv(variant)
    out = []
    for i in tqdm(range(episodes), desc=f"expert fetch {variant}", disable=not progress):
        obs, _ = env.reset(seed=seed * 100_000 + i)
        follow = RouteFollower(SAFE_ROUTE)
        states, actions, rewards = [obs["observation"].copy()], [], []
        for _ in range(SPEC.episode_len):
            a = np.asarray(follow(obs["achieved_goal"]), dtype=np.float64)
            a[:3] += rng.normal(0.0, action_noise, 3)
            a = np.clip(a, -1.0, 1.0)
            obs, r, *_ = env.step(a)
            states.append(obs["observation"].copy())
            actions.append(a)
            rewards.append(r)
        out.append({"observations": np.asarray(states), "actions": np.asarray(actions),
                    "rewards": np.asarray(rewards, dtype=np.float64)})
    env.close()
    return out
