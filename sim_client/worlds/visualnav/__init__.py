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
from sim_client.worlds.base import Column, World, lazy, register_ids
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
    "mstt_visual": {"Target": {"Cost": "0.7±0.6", "Goal": "75%"}},              # MSTT's row
    "id_visual": {"Target": {"Cost": "1.8±1.5", "Goal": "23%"}},                # ID's row
    "diffuser_visual": {"Target": {"Cost": "2.4±3.7", "Goal": "10%"}},          # Diffuser's row
    "diffuser_t_visual": {"Target": {"Cost": "2.2±1.9", "Goal": "16%"}},        # Diffuser_t's row
}

TRAIN_PRESETS = {"mstt_visual": {}}


def register() -> None:
    """Gymnasium ids only: MiniWorld (and its EGL context) loads when an env is made."""
    register_ids(ENV_IDS, "sim_client.worlds.visualnav.env:VisualNavEnv", L.EPISODE_LEN)


def _collect(steps: int = 5000, seed: int = 0, progress: bool = True):
    from sim_client.worlds.visualnav.collect import collect

    stream, meta = collect(steps=steps, seed=seed, progress=progress)
    meta["spec"] = SPEC.to_dict()
    return stream, meta


def _obs_builder(stream, sl):
    from sim_client.worlds.visualnav.collect import obs_builder

    return obs_builder(stream, sl)


def _demo_route(target: str = "Target"):
    """(T, 2) positions the built-in demo's frames were seen from (Cost is measured against them)."""
    from sim_client.worlds.visualnav.demo import demo_route

    return demo_route(target)


def _demo(target: str = "Target", seed: int = 0):
    """(T, 64*64*3) uint8 frames along the open route (``demo.record_demo`` gives (T, 64, 64, 3))."""
    from sim_client.worlds.visualnav.demo import record_demo

    frames, _ = record_demo(target, seed=seed)
    return frames.reshape(len(frames), -1)


def _load_demo(path):
    from sim_client.worlds.visualnav.demo import load_demo

    frames = load_demo(path)
    return frames.reshape(len(frames), -1)


def _save_demo(path, demo):
    from sim_client.worlds.visualnav.demo import save_demo

    return save_demo(path, demo)


def episode_positions(ep):
    return ep["info"]["pos"] if "info" in ep and "pos" in ep["info"] else ep["positions"]


def _metrics(episodes) -> dict:
    """Cost: per episode, the mean distance of every position occupied to the built-in demo's route of
    the world it ran in (the Source world's: the Source route, for a sanity row with its demo)."""
    import numpy as np

    targets = {e.get("target", "Target") for e in episodes}
    routes = {t: _demo_route(t) for t in targets}
    costs = np.array([L.point_to_polyline(episode_positions(e), routes[e.get("target", "Target")]).mean()
                      for e in episodes])
    for e, c in zip(episodes, costs):
        e["path_cost"] = float(c)
    return {"path_cost_mean": float(costs.mean()), "path_cost_std": float(costs.std())}


def _plot_target(target, demo, episodes, out_png, n_paths: int = 20):
    from sim_client.worlds.visualnav.plots import plot_target

    return plot_target(target, _demo_route(target), episodes, out_png, n_paths=n_paths)


def _repeat_action(rng):
    """One of the three actions, uniformly (the runner's loop breaking: MiniWorld runs without
    randomness here, so an agent pressed against a door jamb sees the same frame again and again)."""
    a = [0.0] * SPEC.action_dim
    a[int(rng.integers(SPEC.action_dim))] = 1.0
    return a


def _show_data(observations, out_png):
    from sim_client.worlds.visualnav.demo import filmstrip

    obs = observations[:: max(1, len(observations) // 60)][:60]
    filmstrip(obs, out_png, per_row=10)
    return {"frames_shown": int(len(obs)), "every": int(max(1, len(observations) // 60))}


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
    load_demo=_load_demo,
    save_demo=_save_demo,
    info_keys=("pos",),
    repeat_action=_repeat_action,
    geometry=lazy("sim_client.worlds.visualnav.geometry:geometry"),
    demo_from_path=lazy("sim_client.worlds.visualnav.demo:demo_from_path"),
)
