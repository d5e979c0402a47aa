"""Maze2D's demo-robustness family (``benchmarks/demo_suite.py``): reasonable demos a person might
draw for each target, generated in code. Positions in the maze frame; the corridor is 1 unit wide."""
from __future__ import annotations

from typing import List

import numpy as np

from sim_client.demos import SuiteDemo, jittered, polyline
from sim_client.worlds.maze.layout import corners
from sim_client.worlds.maze.suite import cut_corners, overshoot, rim_end
from sim_client.worlds.maze2d.demo import maze2d_demo
from sim_client.worlds.maze2d.spec import LAYOUT, SPEC


def suite_demos(seed: int = 0) -> List[SuiteDemo]:
    lo, hi = np.asarray(SPEC.bounds_low) + 0.05, np.asarray(SPEC.bounds_high) - 0.05
    route = {t: np.asarray(corners(LAYOUT.route(t)), dtype=np.float64) for t in SPEC.targets}
    goal = np.asarray(SPEC.goal)
    d: List[SuiteDemo] = []
    for t in SPEC.targets:                             # every open route, driven by the controller
        d.append(SuiteDemo(f"{t}-controller", t, maze2d_demo(t, seed=seed), "route"))
    for t in SPEC.targets:                             # corners only (3-4 points)
        d.append(SuiteDemo(f"{t}-corners", t, route[t].copy(), "corners"))
    d.append(SuiteDemo("T1-spacing-0.02", "T1", polyline(route["T1"], 0.02), "spacing"))
    d.append(SuiteDemo("T2-spacing-0.5", "T2", polyline(route["T2"], 0.5), "spacing"))
    d.append(SuiteDemo("T3-spacing-0.2", "T3", polyline(route["T3"], 0.2), "spacing"))
    d.append(SuiteDemo("T1-jitter-0.1", "T1", jittered(polyline(route["T1"], 0.05), 0.1, seed + 1, lo, hi), "jitter"))
    d.append(SuiteDemo("T3-jitter-0.1", "T3", jittered(polyline(route["T3"], 0.05), 0.1, seed + 2, lo, hi), "jitter"))
    d.append(SuiteDemo("T2-corner-cut", "T2", polyline(cut_corners(route["T2"]), 0.05), "corner cutting"))
    d.append(SuiteDemo("T3-overshoot", "T3", np.clip(polyline(overshoot(route["T3"]), 0.05), lo, hi), "overshoot"))
    # a path that hugs the outer wall: route A 0.3 toward the outside (x = 0.7, then y = 4.3)
    hug = np.array([[1.0, 1.0], [0.7, 1.3], [0.7, 4.3], [3.7, 4.3], [4.0, 4.0]])
    d.append(SuiteDemo("T1-hug-wall", "T1", polyline(hug, 0.05), "edge"))
    # end at the rim of the goal region (0.45 of radius 0.5 short of the centre)
    for t in ("T2", "T3"):
        d.append(SuiteDemo(f"{t}-rim-end", t, polyline(rim_end(route[t], goal, SPEC.goal_radius), 0.05), "rim end"))
    return d
