"""The route-knowing expert of a maze world's targets: action-labelled target data for the
baselines that get more target information than MSTT (BC_ta, DARA), and the reference the
transfer tables compare with.

From the reset position it drives the BFS/waypoint controller along the target's shortest route
(D4RL's gains, 10 and -1) to the goal centre, then holds it until the episode ends, with Gaussian
action noise (sigma 0.1) so the data is not one line. Each episode is one Minari episode; rewards
are the world's (1 inside the goal).
"""
from __future__ import annotations

from typing import Dict, List

import numpy as np

from shared.specs import WorldSpec
from sim_client.worlds.maze.layout import MazeLayout


def expert_episodes(layout: MazeLayout, spec: WorldSpec, variant: str, episodes: int, seed: int = 0,
                    action_noise: float = 0.1, progress: bool = True) -> List[Dict[str, np.ndarray]]:
    from sim_client.controllers import pd_action, scripted_episodes
    from sim_client.worlds.maze.controller import RouteDriver
    from sim_client.worlds.maze.env import MazeEnv

    layout.check_variant(variant)
    env = MazeEnv(layout, variant)
    goal = np.asarray(spec.goal, dtype=np.float64)

    def make_policy():
        drive: list = []

        def act(obs):
            o = obs["observation"]
            if not drive:         # the route from where this episode's reset put the ball
                drive.append(RouteDriver.to_goal(layout, variant, o[:2], goal, switch_radius=0.2))
            d = drive[0]
            return d(o[:2], o[2:]) if not d.done else pd_action(o[:2], o[2:], goal)
        return act
    try:
        return scripted_episodes(env, make_policy, episodes, spec.episode_len, seed, action_noise,
                                 desc=f"expert {spec.name} {variant}", progress=progress)
    finally:
        env.close()
