"""Controllers on FetchReach: the straight-line reach law (collector, demos), a route follower,
and the tracking law that follows an option's planned positions (execution ``track``)."""
from __future__ import annotations

import numpy as np

from sim_client.worlds.fetch.env import ACTION_SCALE, FetchReachBoxEnv, box_distance
from sim_client.worlds.fetch.spec import SPEC as FETCH


def reach_action(pos, target, gain: float = 10.0) -> np.ndarray:
    """P action ``gain * (target - pos)`` scaled down (not clipped per axis) so that its largest
    component is at most 1: the gripper moves along the straight line to the target."""
    v = gain * (np.asarray(target, dtype=np.float64) - np.asarray(pos, dtype=np.float64))
    m = np.max(np.abs(v))
    if m > 1.0:
        v = v / m
    return np.concatenate([v, [0.0]])


class RouteFollower:
    """Drives the gripper along straight legs through ``waypoints`` (reach_action per leg);
    moves to the next waypoint within ``switch_radius``; the last waypoint is held."""

    def __init__(self, waypoints, switch_radius: float = 0.04, gain: float = 10.0):
        self.waypoints = np.asarray(waypoints, dtype=np.float64)
        self.i = 0
        self.switch_radius = switch_radius
        self.gain = gain

    def __call__(self, pos) -> np.ndarray:
        while self.i < len(self.waypoints) - 1 and np.linalg.norm(self.waypoints[self.i] - pos) < self.switch_radius:
            self.i += 1
        return reach_action(pos, self.waypoints[self.i], self.gain)


def run_route(variant: str, waypoints, seed: int = 0, steps: int = FETCH.episode_len, env=None) -> dict:
    """One episode of ``RouteFollower(waypoints)``; positions (steps+1, 3), return, cost, flags."""
    own = env is None
    env = env or FetchReachBoxEnv(variant)
    obs, info = env.reset(seed=seed)
    follow = RouteFollower(waypoints)
    pos = [obs["achieved_goal"]]
    ret, cost, first = 0.0, 0.0, None
    for t in range(steps):
        obs, r, _, _, info = env.step(follow(obs["achieved_goal"]))
        pos.append(obs["achieved_goal"])
        ret += r
        cost += info["cost"]
        if info["success"] and first is None:
            first = t + 1
    if own:
        env.close()
    pos = np.asarray(pos)
    return {"positions": pos, "return": ret, "cost": cost, "failed": info["failed"],
            "steps_to_goal": first, "min_box_distance": float(box_distance(pos).min())}


VEL = slice(5, 8)            # grip_velp in the 10-d observation (per-step displacement)


def tracking_action(state, plan, h: int, kp: float = 0.6, kd: float = 0.0, feedforward: bool = True,
                    lookahead: int = 0) -> np.ndarray:
    """Follow an option's planned gripper positions (the runner's ``--execution track``).

    The option's own action at step ``h`` (``feedforward``) plus a correction toward the planned
    state ``lookahead`` steps on: ``(kp * (obs[h+l][:3] - grip) + kd * (obs[h+l][vel] - vel)) / 0.05``
    (FetchReach moves the mocap by 0.05 per unit action; the weld lags it, so a ``kp`` below 1
    closes most of the error in one step). The defaults (MSTT's): at ``h = 0`` the plan starts at
    the current state, so this is the open-loop action. Diffuser's controller,
    ``a = (plan[t+1] pos - pos) + (plan[t+1] vel - vel)`` in 3-D, is ``feedforward=False, lookahead=1``
    with its gains in the world's Diffuser preset."""
    obs = np.asarray(plan["observations"], dtype=np.float64)
    act = np.asarray(plan["actions"], dtype=np.float64)
    s = np.asarray(state, dtype=np.float64)
    nxt = obs[min(h + int(lookahead), len(obs) - 1)]
    a = act[min(h, len(act) - 1)].copy() if feedforward else np.zeros(act.shape[1])
    a[:3] = a[:3] + (kp * (nxt[:3] - s[:3]) + kd * (nxt[VEL] - s[VEL])) / ACTION_SCALE
    return np.clip(a, -1.0, 1.0)
