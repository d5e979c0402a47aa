"""A scripted expert in the FetchReach target world: action-labelled target data for BC_ta and DARA.

The route follower of the built-in demo (straight legs along ``SAFE_ROUTE``, around the box's near
side, the goal held at the end) from the reset position for the whole episode, with Gaussian noise
(sigma 0.1) on the three position actions so the data is not one line."""
from __future__ import annotations

from typing import Dict, List

import numpy as np


def expert_episodes(variant: str, episodes: int, seed: int = 0, action_noise: float = 0.1,
                    progress: bool = True) -> List[Dict[str, np.ndarray]]:
    from sim_client.controllers import scripted_episodes
    from sim_client.worlds.fetch.control import RouteFollower
    from sim_client.worlds.fetch.env import SAFE_ROUTE, FetchReachBoxEnv
    from sim_client.worlds.fetch.spec import SPEC

    if variant not in SPEC.targets:
        raise ValueError(f"no FetchReach expert for {variant!r}; choose one of {', '.join(SPEC.targets)}")
    env = FetchReachBoxEnv(variant)

    def make_policy():
        follow = RouteFollower(SAFE_ROUTE)
        return lambda obs: follow(obs["achieved_goal"])
    try:   # noise on the three position actions only
        return scripted_episodes(env, make_policy, episodes, SPEC.episode_len, seed, action_noise, noise_dims=3,
                                 desc=f"expert fetch {variant}", progress=progress)
    finally:
        env.close()
