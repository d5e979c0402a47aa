"""FetchReach's demo-robustness family (``benchmarks/demo_suite.py``): routes around the box that a
person or a vision-language model might write, generated in code. Gripper positions in metres;
the box spans x 1.3-1.5, y 0.7-1.0, z 0.41-0.59, the workspace x 1.0-1.5, y 0.4-1.1, z 0.4-0.6."""
from __future__ import annotations

from typing import List

import numpy as np

from sim_client.demos import SuiteDemo, jittered, polyline
from sim_client.worlds.fetch.demo import fetch_demo
from sim_client.worlds.fetch.env import GOAL, SAFE_ROUTE, START
from sim_client.worlds.fetch.spec import SPEC


def suite_demos(seed: int = 0) -> List[SuiteDemo]:
    lo, hi = np.asarray(SPEC.bounds_low), np.asarray(SPEC.bounds_high)
    t = "Target"
    d: List[SuiteDemo] = []
    d.append(SuiteDemo("builtin", t, fetch_demo(t, seed=seed), "route"))
    d.append(SuiteDemo("near-corners", t, SAFE_ROUTE.copy(), "corners"))
    d.append(SuiteDemo("near-1cm", t, polyline(SAFE_ROUTE, 0.01), "spacing"))
    d.append(SuiteDemo("near-10cm", t, polyline(SAFE_ROUTE, 0.10), "spacing"))
    d.append(SuiteDemo("near-jitter-1cm", t, jittered(polyline(SAFE_ROUTE, 0.02), 0.01, seed + 1, lo, hi), "jitter"))
    # the long way round along the workspace's far edge (x = 1.0) at the start height, 5 cm
    edge = np.array([START, [1.0, 0.45, 0.45], [1.0, 1.1, 0.45], GOAL])
    d.append(SuiteDemo("edge-far-low-5cm", t, polyline(edge, 0.05), "edge, far, low"))
    d.append(SuiteDemo("edge-far-corners", t, edge.copy(), "corners, edge"))
    wide = np.array([START, [1.05, 0.5, 0.5], [1.05, 1.05, 0.55], GOAL])
    d.append(SuiteDemo("wide-mid-2cm", t, polyline(wide, 0.02), "far, middle"))
    low = np.array([START, [1.1, 0.45, 0.45], [1.1, 1.1, 0.45], GOAL])
    d.append(SuiteDemo("low-3cm", t, polyline(low, 0.03), "far, low"))
    near_low = np.array([START, [1.22, 0.5, 0.45], [1.22, 1.1, 0.45], GOAL])
    d.append(SuiteDemo("left-near-low-3cm", t, polyline(near_low, 0.03), "near, low"))
    near_mid = np.array([START, [1.22, 0.5, 0.5], [1.22, 1.05, 0.5], GOAL])
    d.append(SuiteDemo("left-near-mid-4cm", t, polyline(near_mid, 0.04), "near, middle"))
    diag = np.array([START, [1.2, 0.62, 0.5], GOAL])
    d.append(SuiteDemo("diagonal-8cm", t, polyline(diag, 0.08), "spacing"))
    # corner cutting / overshoot of the near route's corner
    c = SAFE_ROUTE
    a, b = c[1] - c[0], c[2] - c[1]
    cut = [c[0], c[1] - 0.06 * a / np.linalg.norm(a), c[1] + 0.06 * b / np.linalg.norm(b), c[2]]
    d.append(SuiteDemo("near-corner-cut", t, polyline(cut, 0.03), "corner cutting"))
    over = [c[0], c[1] + 0.05 * a / np.linalg.norm(a), c[1], c[2]]
    d.append(SuiteDemo("near-overshoot", t, np.clip(polyline(over, 0.03), lo, hi), "overshoot"))
    # end at the rim of the goal region (4 cm of the 5 cm radius short of the centre)
    rim = SAFE_ROUTE.copy()
    leg = rim[2] - rim[1]
    rim[2] = GOAL - 0.8 * SPEC.goal_radius * leg / np.linalg.norm(leg)
    d.append(SuiteDemo("near-rim-end", t, polyline(rim, 0.03), "rim end"))
    return d
