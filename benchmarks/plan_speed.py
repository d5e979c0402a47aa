#!/usr/bin/env python3
"""Plan p50 in process for a world's MSTT artifacts, beside a reference planner, alternated call by
call so that a shared host's load hits every planner alike (compare the ratios, not only the ms).

    python benchmarks/plan_speed.py --env maze2d_large --artifacts DIR [--calls 200]
        [--variant NAME=plan.FIELD=VALUE ...] [--reference maze2d]

Each planner decides at the points of its world's built-in demo of the first target (every 16th
point, at rest), seeds 0..N-1, one torch thread, after 10 warm-up decisions. Printed per planner:
wall p50 / p90, the median ratio to the first planner, and the process-CPU p50 of one decision.
``--variant`` adds the same artifacts with plan overrides (comma-separated; repeatable); ``--reference`` adds a
world's embedded artifacts ('' for none).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def _case(env: str, path: str, overrides):
    from planner_server.methods import load_planner
    from sim_client.worlds import get_world

    p = load_planner(path, plan_overrides=overrides or None)
    w = get_world(env)
    demo = np.asarray(w.demo(w.spec.targets[0]), np.float32)
    ctx = p.encode_demo(demo)
    a, b = w.spec.skill_slice
    states = np.zeros((len(demo[::16]), w.spec.state_dim), np.float32)
    states[:, a:b] = demo[::16]
    return p, ctx, states


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", required=True, help="the artifacts' world")
    ap.add_argument("--artifacts", required=True, help="MSTT artifact folder")
    ap.add_argument("--calls", type=int, default=200, help="decisions per planner (default 200)")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=plan.FIELD=VALUE",
                    help="the same artifacts with plan overrides, comma-separated "
                         "(NAME=plan.A=1,plan.B=2; repeatable)")
    ap.add_argument("--reference", default="maze2d", help="a world whose embedded artifacts run alongside "
                    "(default maze2d; '' for none)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    from planner_server.methods import embedded_artifacts
    from shared.overrides import plan_overrides

    cases = {f"{args.env} (as trained)": (args.env, args.artifacts, None)}
    for v in args.variant:
        name, _, item = v.partition("=")
        if not item:
            ap.error(f"--variant {v!r}: expected NAME=plan.FIELD=VALUE")
        cases[f"{args.env} {name}"] = (args.env, args.artifacts, plan_overrides(item.split(",")))
    if args.reference:
        found = [q for q in embedded_artifacts() if q.name == args.reference]
        if not found:
            ap.error(f"no embedded artifacts for {args.reference!r}")
        cases[f"{args.reference} embedded"] = (args.reference, str(found[0]), None)
    runs = {name: (*_case(*c), [], []) for name, c in cases.items()}
    for p, ctx, st, _, _ in runs.values():
        for i in range(10):
            p.plan(st[i % len(st)], ctx, seed=i)
    for i in range(args.calls):
        for p, ctx, st, wall, cpu in runs.values():
            t, c = time.perf_counter(), time.process_time()
            p.plan(st[i % len(st)], ctx, seed=i)
            wall.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
    base = None
    for name, (p, _, _, wall, cpu) in runs.items():
        w, c = np.asarray(wall) * 1e3, np.asarray(cpu) * 1e3
        base = w if base is None else base
        info = p.info().to_dict()
        print(f"{name:36s} {info['n_candidates']:>3} x {info['sample_steps']:>2} {info['sampler']} {info['sample_dtype']:8s}"
              f" p50 {np.median(w):7.2f} ms  p90 {np.percentile(w, 90):7.2f}  x{np.median(w / base):.3f}"
              f"  CPU p50 {np.median(c):6.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
