#!/usr/bin/env python3
"""What the goal-conditioned critic costs per decision: ``Planner.plan`` of two artifact folders
(``--before``: a critic of the world's fixed goal; ``--after``: a goal-conditioned one, sent the task's
goal as ``sim-client eval`` sends it), alternated call by call on the same states and seeds in one
process (the order flips every call), after a warm-up of each. One torch thread.

    python benchmarks/bench_goals.py --env maze2d --before runs/art/shipped_maze2d --after planner_server/embedded/maze2d
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", required=True)
    ap.add_argument("--before", required=True, help="artifact folder of the baseline planner")
    ap.add_argument("--after", required=True, help="artifact folder of the planner to compare")
    ap.add_argument("--plans", type=int, default=200, help="plans per planner")
    ap.add_argument("--states", type=int, default=40, help="distinct states (along the built-in demo)")
    args = ap.parse_args(argv)

    import torch

    from planner_server.methods import load_planner
    from sim_client.demos import builtin_demo
    from sim_client.worlds import get_world

    torch.set_num_threads(1)
    world = get_world(args.env)
    demo = builtin_demo(args.env, world.targets[0], seed=0)
    planners = {}
    for name, path in (("before", args.before), ("after", args.after)):
        p = load_planner(path)
        p.warmup()
        goal = list(world.spec.goal) if p.info().takes_goal else None
        planners[name] = (p, p.encode_demo(demo), goal)
    rng = np.random.default_rng(0)
    a, b = world.spec.skill_slice
    states = []
    for _ in range(args.states):              # states along the demo, at rest
        s = np.zeros(world.spec.state_dim, np.float32)
        s[a:b] = demo[rng.integers(len(demo))]
        states.append(s)
    times = {k: [] for k in planners}
    names = list(planners)
    for i in range(args.plans):
        for name in (names if i % 2 == 0 else names[::-1]):
            p, ctx, goal = planners[name]
            t0 = time.perf_counter()
            p.plan(states[i % len(states)], ctx, seed=i, goal=goal)
            times[name].append((time.perf_counter() - t0) * 1e3)
    for name in names:
        t = times[name]
        info = planners[name][0].info()
        print(f"{args.env} {name:<7} takes_goal={str(info.takes_goal):<5} p50 {np.median(t):7.2f} ms   "
              f"p99 {np.percentile(t, 99):7.2f} ms   ({args.plans} plans)")
    print(f"{args.env} p50 ratio after/before {np.median(times['after']) / np.median(times['before']):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
