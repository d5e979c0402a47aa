#!/usr/bin/env python3
"""Demo robustness: a programmatic family of observation-only demos per world, each evaluated.

    python benchmarks/demo_suite.py --env maze2d|fetch [--episodes 50] [--artifacts DIR]
        [--only NAME,NAME] [--set plan.FIELD=VALUE] [--seed 0] [--json OUT]

Every demo is generated in code (the world's family, no hand-picked files), written to a file in one of the
formats ``load_demo`` reads (``.csv``, ``.txt`` with spaces and a comment, ``.json``, ``.npy``,
in turn), loaded back through ``load_demo`` (the path ``sim-client eval --demo FILE`` takes), turned
into a mask by the planner, and run for N episodes (seeds ``seed .. seed+N-1``) in process.

One row per demo: target, file format, points, mask size (feasible tokens), goal %, failure %
(worlds that report it), return, steps to the goal, fallback rate over all decisions and after the
goal was first reached, and, where the world reports it, the closest approach to its forbidden
region. The generic part (files, evaluation, table) names no world; the demo families are
the world's own (``World.demo_suite``, in ``sim_client/worlds/<name>/suite.py``), since what a
"reasonable demo" is depends on the world's geometry.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import List

import numpy as np

FORMATS = (".csv", ".txt", ".json", ".npy")


# ----------------------------------------------------------------------------------------------
# the generic part
# ----------------------------------------------------------------------------------------------

def write_demo_file(folder: Path, name: str, points: np.ndarray, fmt: str) -> Path:
    from sim_client.demos import save_demo

    path = folder / f"{name}{fmt}"
    if fmt == ".txt":            # whitespace-separated with a comment line
        path.write_text(f"# suite demo {name}\n" + "".join(" ".join(f"{v:.5f}" for v in p) + "\n" for p in points))
        return path
    return save_demo(path, points)


def fallback_after_goal(episodes: List[dict]) -> float:
    fb = [f for e in episodes if e["goal"] for f, t in zip(e["fallbacks"], e["plan_t"]) if t >= e["steps"]]
    return sum(f is not None for f in fb) / max(1, len(fb))


def suite_worlds() -> List[str]:
    from sim_client.worlds import get_world, world_names

    return [n for n in world_names() if get_world(n).demo_suite is not None]


def run_suite(env: str, planner, demos: list, episodes: int, seed: int, folder: Path,
              execution: str, replan_every, progress: bool = True, goal=None) -> List[dict]:
    """``goal``: sent with every plan request (a planner whose info says takes_goal: the task's goal,
    as ``sim-client eval`` sends it); None: the planner plans for each demo's last point."""
    from tqdm import tqdm

    from sim_client.demos import load_demo
    from sim_client.evaluate import summarize
    from sim_client.runner import run_episode

    rows = []
    for k, d in enumerate(demos):
        fmt = FORMATS[k % len(FORMATS)]
        path = write_demo_file(folder, d.name, d.points, fmt)
        demo = load_demo(path, env)
        t0 = time.perf_counter()
        handle, n_tok = planner.mask(demo)
        plan_fn = planner.plan_fn(handle, goal=goal) if goal is not None else planner.plan_fn(handle)
        eps = [run_episode(env, d.target, plan_fn, seed=seed + i, execution=execution, replan_every=replan_every)
               for i in tqdm(range(episodes), desc=d.name, disable=not progress, mininterval=1.0, leave=False)]
        res = summarize(env, eps)
        gaps = np.linalg.norm(np.diff(demo, axis=0), axis=1)
        row = {"demo": d.name, "target": d.target, "category": d.category, "format": fmt, "points": int(len(demo)),
               "spacing": float(np.median(gaps)) if len(gaps) else 0.0, "mask_size": int(n_tok),
               "goal": res["goal_rate"], "failure": res.get("failure_rate"), "return": res["return_mean"],
               "steps": res["steps_mean"], "fallback": res["fallback_rate"],
               "fallback_after_goal": fallback_after_goal(eps), "clearance_min": res.get("box_clearance_min"),
               "episodes": episodes, "seconds": round(time.perf_counter() - t0, 1)}
        rows.append(row)
        print(format_row(row), flush=True)
    return rows


HEADER = (f"{'demo':<20}{'target':<7}{'fmt':<6}{'pts':>5}{'mask':>5}{'goal':>6}{'fail':>6}{'return':>8}"
          f"{'steps':>7}{'fb':>6}{'fb@g':>6}{'clear':>7}")


def format_row(r: dict) -> str:
    pct = lambda v: "-" if v is None else f"{100 * v:.0f}%"   # noqa: E731
    clear = "-" if r.get("clearance_min") is None else f"{100 * r['clearance_min']:.1f}"
    return (f"{r['demo']:<20}{r['target']:<7}{r['format']:<6}{r['points']:>5}{r['mask_size']:>5}{pct(r['goal']):>6}"
            f"{pct(r['failure']):>6}{r['return']:>8.1f}{r['steps']:>7.1f}{pct(r['fallback']):>6}"
            f"{pct(r['fallback_after_goal']):>6}{clear:>7}")


def format_table(rows: List[dict]) -> str:
    lines = [HEADER, "-" * len(HEADER)] + [format_row(r) for r in rows]
    worst = min(rows, key=lambda r: (r["goal"], -(r["failure"] or 0), r["return"]))
    lines.append(f"worst: {worst['demo']} (goal {100 * worst['goal']:.0f}%"
                 + (f", failure {100 * worst['failure']:.0f}%" if worst["failure"] is not None else "")
                 + f", return {worst['return']:.1f})")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", required=True, choices=suite_worlds())
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--artifacts", help="artifact folder (default: the embedded one for --env)")
    ap.add_argument("--only", help="comma-separated demo names (default: all)")
    ap.add_argument("--set", action="append", default=[], metavar="plan.FIELD=VALUE", dest="overrides",
                    help="override a test-time plan setting, e.g. --set plan.n_candidates=64")
    ap.add_argument("--demo-dir", help="keep the generated demo files here (default: a temporary folder)")
    ap.add_argument("--list", action="store_true", help="list the demos and exit")
    ap.add_argument("--no-goal", action="store_true",
                    help="send a goal-conditioned planner no goal: it plans for each demo's last point "
                         "(default: the task's goal, as sim-client eval sends it)")
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)

    from sim_client.worlds import get_world

    demos = get_world(args.env).demo_suite(args.seed)
    if args.only:
        want = set(args.only.split(","))
        unknown = want - {d.name for d in demos}
        if unknown:
            ap.error(f"unknown demo(s) {sorted(unknown)}; --list shows them")
        demos = [d for d in demos if d.name in want]
    if args.list:
        for d in demos:
            print(f"{d.name:<20}{d.target:<7}{len(d.points):>5} points  {d.category}")
        return 0
    from sim_client.evaluate import plan_overrides
    from sim_client.planners import InProcess

    over = plan_overrides(args.overrides)
    planner = InProcess(args.artifacts, args.env, plan_overrides=over or None)
    info = planner.info()
    print(HEADER, flush=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="demo-suite-") as tmp:
        folder = Path(args.demo_dir or tmp)
        folder.mkdir(parents=True, exist_ok=True)
        goal = list(get_world(args.env).spec.goal) if info.get("takes_goal") and not args.no_goal else None
        rows = run_suite(args.env, planner, demos, args.episodes, args.seed, folder, info["execution"],
                         info["replan_every"], progress=not args.quiet, goal=goal)
    print(format_table(rows))
    print(f"({args.episodes} episodes per demo, seed {args.seed}, "
          f"{'goal ' + str(goal) + ' sent' if goal is not None else 'no goal sent'}, {time.perf_counter() - t0:.0f} s, "
          f"artifacts {args.artifacts or 'embedded ' + args.env}, manifest {info['manifest_hash'][:12]})")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"env": args.env, "episodes": args.episodes, "seed": args.seed,
                                               "plan_overrides": over, "planner": info, "goal": goal, "rows": rows},
                                              indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
