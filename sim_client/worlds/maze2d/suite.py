"""Maze2D's demo-robustness family (``benchmarks/demo_suite.py``): reasonable demos a person might
draw for each target, generated in code. Positions in the maze frame; the corridor is 1 unit wide."""
from __future__ import annotations

from typing import List

import numpy as np

from sim_client.demos import SuiteDemo, jittered, polyline
from sim_client.worlds.maze2d.demo import maze2d_demo
from sim_client.worlds.maze2d.env import OPEN_ROUTE, ROUTES
from sim_client.worlds.maze2d.spec import SPEC


def suite_demos(seed: int = 0) -> List[SuiteDemo]:
    lo, hi = np.asarray(SPEC.bounds_low) + 0.05, np.asarray(SPEC.bounds_high) - 0.05
    corners = {t: np.asarray(ROUTES[r], dtype=np.float64) for t, r in OPEN_ROUTE.items()}
    goal = np.asarray(SPEC.goal)
    d: List[SuiteDemo] = []
    for t in SPEC.targets:                             # every open route, driven by the controller
        d.append(SuiteDemo(f"{t}-controller", t, maze2d_demo(t, seed=seed), "route"))
    for t in SPEC.targets:                             # corners only (3-4 points)
        d.append(SuiteDemo(f"{t}-corners", t, corners[t].copy(), "corners"))
    d.append(SuiteDemo("T1-spacing-0.02", "T1", polyline(corners["T1"], 0.02), "spacing"))
    d.append(SuiteDemo("T2-spacing-0.5", "T2", polyline(corners["T2"], 0.5), "spacing"))
    d.append(SuiteDemo("T3-spacing-0.2", "T3", polyline(corners["T3"], 0.2), "spacing"))
    d.append(SuiteDemo("T1-jitter-0.1", "T1", jittered(polyline(corners["T1"], 0.05), 0.1, seed + 1, lo, hi), "jitter"))
    d.append(SuiteDemo("T3-jitter-0.1", "T3", jittered(polyline(corners["T3"], 0.05), 0.1, seed + 2, lo, hi), "jitter"))
    # corner cutting: each inner corner replaced by two points 0.35 before and after it
    c = corners["T2"]
    cut = [c[0]]
    for i in range(1, len(c) - 1):
        a, b = c[i] - c[i - 1], c[i + 1] - c[i]
        cut += [c[i] - 0.35 * a / np.linalg.norm(a), c[i] + 0.35 * b / np.linalg.norm(b)]
    cut.append(c[-1])
    d.append(SuiteDemo("T2-corner-cut", "T2", polyline(cut, 0.05), "corner cutting"))
    # overshoot: run 0.3 past each inner corner (toward the outer wall), then come back
    c = corners["T3"]
    over = [c[0]]
    for i in range(1, len(c) - 1):
        a = c[i] - c[i - 1]
        over += [c[i] + 0.3 * a / np.linalg.norm(a), c[i]]
    over.append(c[-1])
    d.append(SuiteDemo("T3-overshoot", "T3", np.clip(polyline(over, 0.05), lo, hi), "overshoot"))
    # a path that hugs the outer wall: route A 0.3 toward the outside (x = 0.7, then y = 4.3)
    hug = np.array([[1.0, 1.0], [0.7, 1.3], [0.7, 4.3], [3.7, 4.3], [4.0, 4.0]])
    d.append(SuiteDemo("T1-hug-wall", "T1", polyline(hug, 0.05), "edge"))
    # end at the rim of the goal region (0.45 of radius 0.5 short of the centre)
    for t in ("T2", "T3"):
        c = corners[t].copy()
        leg = c[-1] - c[-2]
        c[-1] = goal - 0.9 * SPEC.goal_radius * leg / np.linalg.norm(leg)
        d.append(SuiteDemo(f"{t}-rim-end", t, polyline(c, 0.05), "rim end"))
    return d
