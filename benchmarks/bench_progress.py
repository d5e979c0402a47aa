#!/usr/bin/env python3
"""What the demo-progress term (plan.progress_weight) costs per decision: ``Planner.plan`` with and
without the demo's guide, interleaved on the same planner, states and seeds (the guide off is the
ranking by Q alone, as with ``plan.progress_weight=0``).

    python benchmarks/bench_progress.py --env fetch --plans 100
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
    ap.add_argument("--artifacts", help="artifact folder (default: the embedded one)")
    ap.add_argument("--plans", type=int, default=100, help="plans per variant")
    args = ap.parse_args(argv)

    import torch

    from planner_server.methods import embedded_artifacts, load_planner
    from sim_client.worlds import get_world

    torch.set_num_threads(1)
    path = args.artifacts or str(next(p for p in embedded_artifacts() if p.name == args.env))
    p = load_planner(path)
    if p.config.plan.progress_weight <= 0:          # measure the term even where it is off
        p = load_planner(path, plan_overrides={"progress_weight": 10.0})
    demo = get_world(args.env).demo_suite(0)[0].points
    ctx = p.encode_demo(demo)
    from planner_server.methods.base import DemoContext

    off = DemoContext(mask=ctx.mask, n_windows=ctx.n_windows, data=None)     # the same mask, no guide
    rng = np.random.default_rng(0)
    a, b = p.spec.skill_slice
    states = []
    for _ in range(20):                      # states along the demo
        s = np.zeros(p.spec.state_dim, np.float32)
        s[a:b] = demo[rng.integers(len(demo))]
        states.append(s)
    t_off, t_on = [], []
    for i in range(args.plans):
        order = ((ctx, t_on), (off, t_off)) if i % 2 == 0 else ((off, t_off), (ctx, t_on))
        for c, out in order:
            t0 = time.perf_counter()
            p.plan(states[i % 20], c, seed=i)
            out.append((time.perf_counter() - t0) * 1e3)
    for name, t in (("Q only", t_off), ("Q + progress", t_on)):
        print(f"{args.env} {name:<13} p50 {np.median(t):7.2f} ms   p99 {np.percentile(t, 99):7.2f} ms   ({args.plans} plans)")
    print(f"{args.env} p50 ratio {np.median(t_on) / np.median(t_off):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
