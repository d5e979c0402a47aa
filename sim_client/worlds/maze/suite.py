"""A maze world's demo-robustness family (``benchmarks/demo_suite.py``), generated from its map:
per target, the controller's route, its corners only, two point spacings, Gaussian jitter, corner
cutting, overshoot past the corners, and an end at the goal region's rim. Positions in the maze
frame; corridors are one unit wide."""
from __future__ import annotations

from typing import List

import numpy as np

from shared.specs import WorldSpec
from sim_client.demos import SuiteDemo, jittered, polyline
from sim_client.worlds.maze.layout import MazeLayout, corners


def cut_corners(c: np.ndarray, by: float = 0.35) -> np.ndarray:
    """Each inner corner replaced by two points ``by`` before and after it."""
    out = [c[0]]
    for i in range(1, len(c) - 1):
        a, b = c[i] - c[i - 1], c[i + 1] - c[i]
        out += [c[i] - by * a / np.linalg.norm(a), c[i] + by * b / np.linalg.norm(b)]
    out.append(c[-1])
    return np.asarray(out)


def overshoot(c: np.ndarray, by: float = 0.3) -> np.ndarray:
    """Run ``by`` past each inner corner (toward the outer wall), then come back."""
    out = [c[0]]
    for i in range(1, len(c) - 1):
        a = c[i] - c[i - 1]
        out += [c[i] + by * a / np.linalg.norm(a), c[i]]
    out.append(c[-1])
    return np.asarray(out)


def rim_end(c: np.ndarray, goal: np.ndarray, radius: float) -> np.ndarray:
    """The corners with the last one moved to 0.9 of the goal radius short of the goal's centre."""
    c = c.copy()
    leg = c[-1] - c[-2]
    c[-1] = goal - 0.9 * radius * leg / np.linalg.norm(leg)
    return c


def suite_demos(layout: MazeLayout, spec: WorldSpec, seed: int = 0) -> List[SuiteDemo]:
    from sim_client.worlds.maze.demo import route_demo

    lo, hi = np.asarray(spec.bounds_low) + 0.05, np.asarray(spec.bounds_high) - 0.05
    goal = np.asarray(spec.goal)
    d: List[SuiteDemo] = []
    for k, t in enumerate(spec.targets):
        c = np.asarray(corners(layout.route(t)), dtype=np.float64)
        d.append(SuiteDemo(f"{t}-controller", t, route_demo(layout, t, seed=seed), "route"))
        d.append(SuiteDemo(f"{t}-corners", t, c.copy(), "corners"))
        d.append(SuiteDemo(f"{t}-spacing-0.02", t, polyline(c, 0.02), "spacing"))
        d.append(SuiteDemo(f"{t}-spacing-0.5", t, polyline(c, 0.5), "spacing"))
        d.append(SuiteDemo(f"{t}-jitter-0.1", t, jittered(polyline(c, 0.05), 0.1, seed + 1 + k, lo, hi), "jitter"))
        if len(c) > 2:
            d.append(SuiteDemo(f"{t}-corner-cut", t, polyline(cut_corners(c), 0.05), "corner cutting"))
            d.append(SuiteDemo(f"{t}-overshoot", t, np.clip(polyline(overshoot(c), 0.05), lo, hi), "overshoot"))
        d.append(SuiteDemo(f"{t}-rim-end", t, polyline(rim_end(c, goal, spec.goal_radius), 0.05), "rim end"))
    return d
