"""The point-mass world, as an MSTT plug-in: ``WORLD`` is the whole entry (``mstt.worlds`` entry point)."""
from __future__ import annotations

from functools import partial

import numpy as np

from sim_client.worlds.base import Column, World, register_ids
from mstt_pointmass.spec import SPEC, START, STEP

ENV_IDS = {"Source": "pointmass/PointMass-Source-v0", "Wall": "pointmass/PointMass-Wall-v0"}
ROUTES = {"Source": [START, SPEC.goal], "Wall": [START, (0.5, 0.85), SPEC.goal]}


def collect(steps: int, seed: int, progress: bool = False):
    """Source data: a noisy proportional controller to uniformly random goals (the D4RL protocol)."""
    from mstt_pointmass.env import PointMassEnv

    rng = np.random.default_rng(seed)
    env = PointMassEnv("Source")
    obs, _ = env.reset(seed=seed)
    states, actions = [obs["observation"]], []
    goal = rng.uniform(0, 1, 2)
    for _ in range(steps):
        if np.linalg.norm(goal - env.p) < 0.05:
            goal = rng.uniform(0, 1, 2)
        a = np.clip((goal - env.p) / STEP + rng.normal(0, 0.3, 2), -1, 1)
        obs, *_ = env.step(a)
        actions.append(a)
        states.append(obs["observation"])
    o = np.asarray(states)
    return ({"observations": o, "actions": np.asarray(actions), "rewards": SPEC.reward(o[1:])},
            {"controller": "noisy proportional, uniform goals", "chunk": 1000})


def obs_builder(stream, sl):
    o = stream["observations"][sl].astype(np.float64)
    return {"observation": o, "achieved_goal": o.copy(), "desired_goal": np.broadcast_to(SPEC.goal, o.shape).copy()}


def demo(target: str, seed: int = 0):
    """The observation-only demo of a variant: its route's corners, 0.04 apart."""
    from sim_client.demos import polyline

    return polyline(ROUTES[target], 0.04)


WORLD = World(
    spec=SPEC, env_ids=ENV_IDS,
    register=partial(register_ids, ENV_IDS, "mstt_pointmass.env:PointMassEnv", SPEC.episode_len),
    collect=collect, obs_builder=obs_builder, demo=demo, dataset_id="pointmass/source-v0",
    description="A point mass that must go over a wall (an MSTT plug-in world).",
    columns=(Column("Return", "return"), Column("Steps", "steps"), Column("Goal", "goal_rate", "percent")),
    train_presets={"mstt": {"tokenizer.codebook_size": 32, "plan.replan_every": 4}},
)
