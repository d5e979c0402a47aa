"""A scripted expert in the Maze2D target worlds: action-labelled target data for the baselines
that the paper gives more target information than MSTT (BC_ta, DARA).

The expert knows the target's open route: the waypoint PD controller (D4RL's gains, 10 and -1)
through the route's cell centres from the reset position (start cell ± 0.25), then holds the goal
centre until the episode ends (350 steps), with Gaussian action noise (sigma 0.1) so the data is
not one line. Each episode is one Minari episode; rewards are the world's (1 inside the goal).
"""
from __future__ import annotations

from typing import Dict, List

import numpy as np

from sim_client.worlds.maze2d.spec import SPEC as MAZE2D


def expert_episodes(variant: str, episodes: int, seed: int = 0, action_noise: float = 0.1,
                    progress: bool = True) -> List[Dict[str, np.ndarray]]:
    from sim_client.controllers import WaypointFollower, pd_action, scripted_episodes
    from sim_client.worlds.maze2d.env import OPEN_ROUTE, Maze2DEnv, route_waypoints

    if variant not in OPEN_ROUTE:
        raise ValueError(f"no Maze2D expert for {variant!r}; choose one of {', '.join(OPEN_ROUTE)}")
    env = Maze2DEnv(variant)

    def make_policy():
        follow = WaypointFollower(route_waypoints(OPEN_ROUTE[variant]), switch_radius=0.2)

        def act(obs):
            o = obs["observation"]
            return follow(o[:2], o[2:]) if not follow.done else pd_action(o[:2], o[2:], MAZE2D.goal)
        return act
    try:
        return scripted_episodes(env, make_policy, episodes, MAZE2D.episode_len, seed, action_noise,
                                 desc=f"expert maze2d {variant}", progress=progress)
    finally:
        env.close()
