"""Executing an option in a maze world (the runner's execution ``track``)."""
from __future__ import annotations

import numpy as np


def tracking_action(state, plan, h: int, kp: float = 10.0, kd: float = 1.0, feedforward: bool = True) -> np.ndarray:
    """The option's action at step ``h`` (unless ``feedforward`` is off) plus a PD correction toward
    its next planned state. Diffuser's controller ``(plan[t+1][:2] - pos) + (plan[t+1][2:] - vel)`` is
    ``kp=1, kd=10, feedforward=False``."""
    obs, act = plan["observations"], plan["actions"]
    nxt = obs[min(h + 1, len(obs) - 1)]
    if h + 1 >= len(obs):   # past the last planned state: extrapolate one step
        nxt = obs[-1].copy()
        nxt[:2] = obs[-1][:2] + obs[-1][2:] * 0.01
    a = (act[h] if feedforward else 0.0) + kp * (nxt[:2] - state[:2]) + kd * (nxt[2:] - state[2:]) * 0.1
    return np.clip(a, -1.0, 1.0)
