#!/usr/bin/env python3
"""The route-knowing expert's row of a transfer table: a world's scripted expert (``World.expert``,
the action-labelled data of ``sim-client collect --expert``) run for N episodes per variant, summed
up like ``sim-client eval`` (Return, Steps to the goal, Goal %, and the world's own metrics).

    python benchmarks/expert_table.py --env maze2d_large [--targets T1,T2,T3,Source] [--episodes 100]
        [--seed 0] [--json OUT]

Episode ``i`` resets with seed ``seed * 100000 + i`` (the expert's own seeding). No planner is loaded.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def expert_rows(env: str, targets, episodes: int, seed: int, progress: bool = True) -> dict:
    from sim_client.worlds import get_world

    world = get_world(env)
    world.register()
    out = {}
    for t in targets:
        eps = world.expert(t, episodes, seed=seed, progress=progress)
        recs = []
        for e in eps:
            r = np.asarray(e["rewards"])
            hit = np.nonzero(r > 0)[0] if world.spec.reward_kind == "inside_goal" else np.nonzero(r == 0)[0]
            first = int(hit[0]) + 1 if len(hit) else len(r)
            recs.append({"return": float(r.sum()), "steps": first, "goal": bool(len(hit))})
        ret = np.array([x["return"] for x in recs])
        steps = np.array([x["steps"] for x in recs])
        row = {"episodes": len(recs), "goal_rate": float(np.mean([x["goal"] for x in recs])),
               "return_mean": float(ret.mean()), "return_std": float(ret.std()),
               "steps_mean": float(steps.mean()), "steps_std": float(steps.std())}
        if world.metrics is not None:
            try:
                row.update(world.metrics(recs))
            except KeyError:        # a world metric that needs planner records (options, costs)
                pass
        out[t] = row
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", required=True, help="a world with a scripted expert (World.expert)")
    ap.add_argument("--targets", help="comma-separated variants (default: the world's targets; Source allowed)")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)

    from sim_client.tables import format_table
    from sim_client.worlds import get_world

    world = get_world(args.env)
    if world.expert is None:
        ap.error(f"{args.env} has no scripted expert")
    targets = args.targets.split(",") if args.targets else list(world.targets)
    t0 = time.perf_counter()
    rows = expert_rows(args.env, targets, args.episodes, args.seed, progress=not args.quiet)
    print(format_table(args.env, rows, method="expert"))
    print(f"(route-knowing expert, {args.episodes} episodes per variant, seed {args.seed}, "
          f"{time.perf_counter() - t0:.0f} s)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({args.env: rows, "meta": {"episodes": args.episodes, "seed": args.seed,
                                                                        "method": "expert"}}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
