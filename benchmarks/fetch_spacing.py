#!/usr/bin/env python3
"""Does the demo's point spacing matter? FetchReach Target with hand-drawn demos at several spacings.

A hand-drawn demo is the straight legs START -> (1.2, 0.6, 0.5) -> GOAL (the built-in demo's
route, around the box's near corner), written as a CSV file with a point every ``s`` metres
(the gripper moves about 0.03 m per step, so 0.05 is 1.7x the robot's speed). Each file goes
through ``load_demo`` (the same path as ``sim-client eval --demo FILE``) and the planner's mask
inference (arc-length resampling at ``plan.demo_speeds`` x the dataset's median speed), then N
episodes run in process. Reported per demo: points, feasible tokens, goal %, failure %, cost,
return, and the closest any executed path came to the box (negative = inside).

    python benchmarks/fetch_spacing.py [--artifacts DIR] [--episodes 100] [--spacings 0.02,0.05,0.08]
        [--out-dir bench_fetch_spacing]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def write_demo(path: Path, spacing: float) -> np.ndarray:
    from planner_server.methods.mstt.progress import resample_polyline
    from sim_client.worlds.fetch.env import SAFE_ROUTE

    pts = resample_polyline(SAFE_ROUTE, spacing)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"# hand-drawn FetchReach demo, a point every {spacing} m (x, y, z)\n"
                    + "\n".join(", ".join(f"{v:.4f}" for v in p) for p in pts) + "\n")
    return pts


def signed_box_distance(p: np.ndarray) -> float:
    from sim_client.worlds.fetch.env import BOX_CENTER, BOX_HALF, box_distance

    d = box_distance(p)
    inside = np.max(np.abs(p - BOX_CENTER) - BOX_HALF, axis=-1)      # < 0 inside
    return float(np.where(d > 0, d, inside).min())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--artifacts", help="fetch artifact folder (default: the embedded one)")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--spacings", default="0.02,0.05,0.08")
    ap.add_argument("--builtin", action="store_true", help="also run the built-in demo (the robot's own spacing)")
    ap.add_argument("--execution", choices=["open_loop", "track"], default=None)
    ap.add_argument("--out-dir", default="bench_fetch_spacing")
    args = ap.parse_args(argv)

    from sim_client.demos import builtin_demo, load_demo
    from sim_client.evaluate import plot_target, summarize
    from sim_client.planners import InProcess
    from sim_client.runner import run_episode

    out = Path(args.out_dir)
    planner = InProcess(args.artifacts, "fetch")
    info = planner.info()
    execution = args.execution or info["execution"]
    demos = {}
    if args.builtin:
        demos["builtin"] = builtin_demo("fetch", "Target", seed=0)
    for s in [float(v) for v in args.spacings.split(",") if v]:
        f = out / f"demo_{int(round(s * 100))}cm.csv"
        write_demo(f, s)
        demos[f"{s * 100:g} cm"] = load_demo(f, "fetch")
    rows = {}
    for name, demo in demos.items():
        mask, n_tok = planner.mask(demo)
        plan_fn = planner.plan_fn(mask)
        t0 = time.perf_counter()
        eps = [run_episode("fetch", "Target", plan_fn, seed=i, execution=execution,
                           replan_every=info["replan_every"]) for i in range(args.episodes)]
        res = summarize("fetch", eps)
        spacing = np.linalg.norm(np.diff(demo, axis=0), axis=1)
        res.update({"demo_points": int(len(demo)), "demo_spacing_median": float(np.median(spacing)),
                    "feasible_tokens": n_tok, "min_box_distance": min(signed_box_distance(e["states"][:, :3]) for e in eps),
                    "seconds": round(time.perf_counter() - t0, 1)})
        rows[name] = res
        plot_target("fetch", "Target", demo, eps, out / f"fetch_Target_{name.replace(' ', '')}.png")
        print(f"{name:>8}: {len(demo):3d} points ({res['demo_spacing_median'] * 100:.1f} cm apart), "
              f"{n_tok:3d} tokens | goal {res['goal_rate'] * 100:5.1f}%  failure {res['failure_rate'] * 100:4.1f}%  "
              f"cost {res['cost_mean']:.2f}  return {res['return_mean']:.2f}±{res['return_std']:.2f}  "
              f"closest to box {res['min_box_distance'] * 100:.1f} cm  ({res['seconds']} s)", flush=True)
    planner.close()
    out.mkdir(parents=True, exist_ok=True)
    (out / "fetch_spacing.json").write_text(json.dumps({"execution": execution, "episodes": args.episodes,
                                                        "planner": info, "results": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
