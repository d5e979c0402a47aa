"""Planner latency in-process, and batched selection vs a literal Algorithm 2 loop.

    python benchmarks/bench_planner.py [--artifacts DIR] [--threads 1] [--max-rounds 2]

1. p50 / p99 of ``Planner.plan`` over the decision states of real T1-T3 episodes.
2. Batched Algorithm 2 (N candidates in one pass, filter, argmax Q) against the literal loop of
   Algorithm 2 (sample one candidate, encode it, reject if masked, repeat until one is feasible),
   as time per decision; the literal loop returns the first feasible sample (no Q ranking).
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--artifacts", default=None)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--max-rounds", type=int, default=None)
    ap.add_argument("--n-candidates", type=int, default=None)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--no-literal", action="store_true", help="skip the literal Algorithm 2 loop")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from planner_server.methods import embedded_artifacts, load_planner
    from sim_client.worlds.maze2d.demo import maze2d_demo
    from sim_client.runner import run_episode

    path = args.artifacts or str([p for p in embedded_artifacts() if p.name == "maze2d"][0])
    over = {k: v for k, v in {"max_rounds": args.max_rounds, "n_candidates": args.n_candidates}.items() if v}
    p = load_planner(path, plan_overrides=over or None)
    states, masks = [], []
    for target in ("T1", "T2", "T3"):
        mask = p.encode_demo(maze2d_demo(target))
        for ep in range(args.episodes):
            def fn(s, seed, mask=mask):
                states.append(np.asarray(s, np.float32))
                masks.append(mask)
                return p.plan(s, mask, seed=seed)
            run_episode("maze2d", target, fn, seed=ep, execution=p.config.plan.execution,
                        replan_every=p.config.plan.replan_every)
    lat = []
    for s, m in zip(states, masks):
        t0 = time.perf_counter()
        p.plan(s, m, seed=0)
        lat.append((time.perf_counter() - t0) * 1000)
    lat = np.array(lat)

    # literal Algorithm 2: one candidate at a time until a feasible token (cap: K*N samples)
    cap = p.config.plan.max_rounds * p.config.plan.n_candidates
    sub = [] if args.no_literal else list(range(0, len(states), max(1, len(states) // 40)))
    lit, lit_samples, lit_fail = [], [], 0
    with torch.no_grad():
        for i in sub:
            s = torch.tensor(states[i])[None]
            t0 = time.perf_counter()
            for k in range(cap):
                tok = p._candidates(s, p._noise([k], 1))[2]
                if masks[i].mask[int(tok[0])]:
                    break
            else:
                lit_fail += 1
            lit.append((time.perf_counter() - t0) * 1000)
            lit_samples.append(k + 1)
    bat = lat[sub] if sub else lat
    lit = lit or [float("nan")]
    lit_samples = lit_samples or [0]
    print(json.dumps({
        "artifacts": path, "threads": torch.get_num_threads(), "decisions": int(len(lat)),
        "n_candidates": p.config.plan.n_candidates, "max_rounds": p.config.plan.max_rounds,
        "plan_ms": {"p50": float(np.percentile(lat, 50)), "p90": float(np.percentile(lat, 90)),
                    "p99": float(np.percentile(lat, 99)), "mean": float(lat.mean())},
        "literal_alg2": {"ms_mean": float(np.mean(lit)), "samples_mean": float(np.mean(lit_samples)),
                         "no_feasible_within_cap": lit_fail, "cap": cap},
        "batched_same_states_ms_mean": float(bat.mean()),
        "literal_over_batched": float(np.mean(lit) / bat.mean()),
    }, indent=1))


if __name__ == "__main__":
    main()
