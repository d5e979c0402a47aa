"""VisualNav: first-person visual navigation from an image demonstration (the paper's Table 3 world,
Habitat ReplicaCAD in the paper; Farama MiniWorld here).

Four textured rooms (``layout.py``), 64x64 RGB observations, actions turn left / turn right / move
forward (30 deg, 0.25 m), 500 steps, a fixed start in room A and goal in room C (success within
0.6 m). ``Target`` puts a box in the D-C doorway, the shortest route, which the source data drives
most between these rooms; the one open route is A -> B -> C. Position and heading are in ``info``
only; a method sees the frames.

Importing this package does not import MiniWorld (``env.py`` does, with headless EGL rendering).
"""
from __future__ import annotations

from shared.specs import WorldSpec
from sim_client.worlds.base import Column, World
from sim_client.worlds.visualnav import layout as L

ENV_IDS = {v: f"mstt/VisualNav-{v}-v0" for v in ("Source", "Target")}
DATASET_ID = "mstt/visualnav-source-v0"

SPEC = WorldSpec(
    name="visualnav",
    state_dim=64 * 64 * 3,           # the frame, flattened row-major from (64, 64, 3), pixels 0..255
    action_dim=3,                    # one-hot over turn_left, turn_right, move_forward
    skill_slice=(0, 64 * 64 * 3),    # skills and demos see the whole frame
    horizon=8,                       # H = 8 (appendix B)
    goal=(),                         # the goal is a place, not an observation: reward comes from the env
    goal_radius=L.GOAL_RADIUS,
    episode_len=L.EPISODE_LEN,
    reward_kind="inside_goal",
    bounds_low=(0.0,),
    bounds_high=(255.0,),
    max_step=L.FORWARD_STEP,
    gamma=0.99,
    targets=("Target",),
    obs_shape=(64, 64, 3),
    discrete_actions=True,
)

PAPER = {   # Table 3 (Habitat ReplicaCAD): Cost = mean deviation from the demonstrated trajectory
    "Diffuser": {"Target": {"Cost": "2.4±3.7", "Goal": "10%"}},
    "Diffuser_t": {"Target": {"Cost": "2.2±1.9", "Goal": "16%"}},
    "ID": {"Target": {"Cost": "1.8±1.5", "Goal": "23%"}},
    "MSTT": {"Target": {"Cost": "0.7±0.6", "Goal": "75%"}},
}

TRAIN_PRESETS = {"mstt_visual": {}}


def register() -> None:
    from sim_client.worlds.visualnav.env import register as _register

    _register()


def _collect(steps: int = 5000, seed: int = 0, progress: bool = True):
    from sim_client.worlds.visualnav.collect import collect

    stream, meta = collect(steps=steps, seed=seed, progress=progress)
    meta["spec"] = SPEC.to_dict()
    return stream, meta


def _obs_builder(stream, sl):
    from sim_client.worlds.visualnav.collect import obs_builder

    return obs_builder(stream, sl)


def _demo(target: str = "Target", seed: int = 0):
    """(T, 64*64*3) uint8 frames along the open route (``demo.record_demo`` gives (T, 64, 64, 3))."""
    from sim_client.worlds.visualnav.demo import record_demo

    frames, _ = record_demo(target, seed=seed)
    return frames.reshape(len(frames), -1)


def _metrics(episodes) -> dict:
    import numpy as np

    costs = [e["path_cost"] for e in episodes if "path_cost" in e]
    if not costs:
        return {}
    return {"path_cost_mean": float(np.mean(costs)), "path_cost_std": float(np.std(costs))}


def _plot_target(target, demo, episodes, out_png):
    from sim_client.worlds.visualnav.demo import record_demo
    from sim_client.worlds.visualnav.plots import plot_target

    _, demo_path = record_demo(target)
    return plot_target(target, demo_path, episodes, out_png)


def _show_data(observations, out_png):
    raise ValueError("visualnav: draw the data from its poses with sim_client.worlds.visualnav.plots.show_data")


WORLD = World(
    spec=SPEC,
    env_ids=ENV_IDS,
    register=register,
    collect=_collect,
    obs_builder=_obs_builder,
    demo=_demo,
    dataset_id=DATASET_ID,
    description="MiniWorld four-room apartment, 64x64 RGB, turn/forward actions; source data from a "
                "noisy grid-A* shortest-path follower toward random goals.",
    metrics=_metrics,
    columns=(Column("Cost", "path_cost"), Column("Goal", "goal_rate", "percent"), Column("Steps", "steps")),
    paper=PAPER,
    plot_target=_plot_target,
    show_data=_show_data,
    train_presets=TRAIN_PRESETS,
)
