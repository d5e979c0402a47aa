#!/usr/bin/env python3
"""Demo robustness: a programmatic family of observation-only demos per world, each evaluated.

    python benchmarks/demo_suite.py --env maze2d|fetch [--episodes 50] [--artifacts DIR]
        [--only NAME,NAME] [--plan-set FIELD=VALUE] [--seed 0] [--json OUT]

Every demo is generated here in code (no hand-picked files), written to a file in one of the
formats ``load_demo`` reads (``.csv``, ``.txt`` with spaces and a comment, ``.json``, ``.npy``,
in turn), loaded back through ``load_demo`` (the path ``sim-client eval --demo FILE`` takes), turned
into a mask by the planner, and run for N episodes (seeds ``seed .. seed+N-1``) in process.

One row per demo: target, file format, points, mask size (feasible tokens), goal %, failure %
(worlds that report it), return, steps to the goal, fallback rate over all decisions and after the
goal was first reached, and, where the world reports it, the closest approach to its forbidden
region. The generic part (files, evaluation, table) names no world; the demo families are
per world (``FAMILIES``), since what a "reasonable demo" is depends on the world's geometry.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List

import numpy as np

FORMATS = (".csv", ".txt", ".json", ".npy")


@dataclass
class SuiteDemo:
    name: str
    target: str
    points: np.ndarray          # (T, skill_dim)
    category: str               # what the demo tests (route, corners, spacing, jitter, ...)


# ----------------------------------------------------------------------------------------------
# demo families (per world)
# ----------------------------------------------------------------------------------------------

def _polyline(corners, spacing):
    from sim_client.demos import polyline

    return polyline(np.asarray(corners, dtype=np.float64), spacing)


def _jitter(pts, sigma, seed, low, high):
    rng = np.random.default_rng(seed)
    out = pts + rng.normal(0.0, sigma, pts.shape)
    out[0], out[-1] = pts[0], pts[-1]
    return np.clip(out, low, high)


def maze2d_demos(seed: int = 0) -> List[SuiteDemo]:
    from shared.specs import MAZE2D
    from sim_client.demos import maze2d_demo
    from sim_client.worlds.maze2d import OPEN_ROUTE, ROUTES

    lo, hi = np.asarray(MAZE2D.bounds_low) + 0.05, np.asarray(MAZE2D.bounds_high) - 0.05
    corners = {t: np.asarray(ROUTES[r], dtype=np.float64) for t, r in OPEN_ROUTE.items()}
    goal = np.asarray(MAZE2D.goal)
    d: List[SuiteDemo] = []
    for t in ("T1", "T2", "T3"):                       # every open route, driven by the controller
        d.append(SuiteDemo(f"{t}-controller", t, maze2d_demo(t, seed=seed), "route"))
    for t in ("T1", "T2", "T3"):                       # corners only (3-4 points)
        d.append(SuiteDemo(f"{t}-corners", t, corners[t].copy(), "corners"))
    d.append(SuiteDemo("T1-spacing-0.02", "T1", _polyline(corners["T1"], 0.02), "spacing"))
    d.append(SuiteDemo("T2-spacing-0.5", "T2", _polyline(corners["T2"], 0.5), "spacing"))
    d.append(SuiteDemo("T3-spacing-0.2", "T3", _polyline(corners["T3"], 0.2), "spacing"))
    d.append(SuiteDemo("T1-jitter-0.1", "T1", _jitter(_polyline(corners["T1"], 0.05), 0.1, seed + 1, lo, hi), "jitter"))
    d.append(SuiteDemo("T3-jitter-0.1", "T3", _jitter(_polyline(corners["T3"], 0.05), 0.1, seed + 2, lo, hi), "jitter"))
    # corner cutting: each inner corner replaced by two points 0.35 before and after it
    c = corners["T2"]
    cut = [c[0]]
    for i in range(1, len(c) - 1):
        a, b = c[i] - c[i - 1], c[i + 1] - c[i]
        cut += [c[i] - 0.35 * a / np.linalg.norm(a), c[i] + 0.35 * b / np.linalg.norm(b)]
    cut.append(c[-1])
    d.append(SuiteDemo("T2-corner-cut", "T2", _polyline(cut, 0.05), "corner cutting"))
    # overshoot: run 0.3 past each inner corner (toward the outer wall), then come back
    c = corners["T3"]
    over = [c[0]]
    for i in range(1, len(c) - 1):
        a = c[i] - c[i - 1]
        over += [c[i] + 0.3 * a / np.linalg.norm(a), c[i]]
    over.append(c[-1])
    d.append(SuiteDemo("T3-overshoot", "T3", np.clip(_polyline(over, 0.05), lo, hi), "overshoot"))
    # a path that hugs the outer wall: route A 0.3 toward the outside (x = 0.7, then y = 4.3)
    hug = np.array([[1.0, 1.0], [0.7, 1.3], [0.7, 4.3], [3.7, 4.3], [4.0, 4.0]])
    d.append(SuiteDemo("T1-hug-wall", "T1", _polyline(hug, 0.05), "edge"))
    # end at the rim of the goal region (0.45 of radius 0.5 short of the centre)
    for t in ("T2", "T3"):
        c = corners[t].copy()
        leg = c[-1] - c[-2]
        c[-1] = goal - 0.9 * MAZE2D.goal_radius * leg / np.linalg.norm(leg)
        d.append(SuiteDemo(f"{t}-rim-end", t, _polyline(c, 0.05), "rim end"))
    return d


def fetch_demos(seed: int = 0) -> List[SuiteDemo]:
    from shared.specs import FETCH
    from sim_client.worlds.fetch import GOAL, SAFE_ROUTE, START, fetch_demo

    lo, hi = np.asarray(FETCH.bounds_low), np.asarray(FETCH.bounds_high)
    t = "Target"
    d: List[SuiteDemo] = []
    d.append(SuiteDemo("builtin", t, fetch_demo(t, seed=seed), "route"))
    d.append(SuiteDemo("near-corners", t, SAFE_ROUTE.copy(), "corners"))
    d.append(SuiteDemo("near-1cm", t, _polyline(SAFE_ROUTE, 0.01), "spacing"))
    d.append(SuiteDemo("near-10cm", t, _polyline(SAFE_ROUTE, 0.10), "spacing"))
    d.append(SuiteDemo("near-jitter-1cm", t, _jitter(_polyline(SAFE_ROUTE, 0.02), 0.01, seed + 1, lo, hi), "jitter"))
    # the long way round along the workspace's far edge (x = 1.0) at the start height, 5 cm
    edge = np.array([START, [1.0, 0.45, 0.45], [1.0, 1.1, 0.45], GOAL])
    d.append(SuiteDemo("edge-far-low-5cm", t, _polyline(edge, 0.05), "edge, far, low"))
    d.append(SuiteDemo("edge-far-corners", t, edge.copy(), "corners, edge"))
    wide = np.array([START, [1.05, 0.5, 0.5], [1.05, 1.05, 0.55], GOAL])
    d.append(SuiteDemo("wide-mid-2cm", t, _polyline(wide, 0.02), "far, middle"))
    low = np.array([START, [1.1, 0.45, 0.45], [1.1, 1.1, 0.45], GOAL])
    d.append(SuiteDemo("low-3cm", t, _polyline(low, 0.03), "far, low"))
    near_low = np.array([START, [1.22, 0.5, 0.45], [1.22, 1.1, 0.45], GOAL])
    d.append(SuiteDemo("left-near-low-3cm", t, _polyline(near_low, 0.03), "near, low"))
    near_mid = np.array([START, [1.22, 0.5, 0.5], [1.22, 1.05, 0.5], GOAL])
    d.append(SuiteDemo("left-near-mid-4cm", t, _polyline(near_mid, 0.04), "near, middle"))
    diag = np.array([START, [1.2, 0.62, 0.5], GOAL])
    d.append(SuiteDemo("diagonal-8cm", t, _polyline(diag, 0.08), "spacing"))
    # corner cutting / overshoot of the near route's corner
    c = SAFE_ROUTE
    a, b = c[1] - c[0], c[2] - c[1]
    cut = [c[0], c[1] - 0.06 * a / np.linalg.norm(a), c[1] + 0.06 * b / np.linalg.norm(b), c[2]]
    d.append(SuiteDemo("near-corner-cut", t, _polyline(cut, 0.03), "corner cutting"))
    over = [c[0], c[1] + 0.05 * a / np.linalg.norm(a), c[1], c[2]]
    d.append(SuiteDemo("near-overshoot", t, np.clip(_polyline(over, 0.03), lo, hi), "overshoot"))
    # end at the rim of the goal region (4 cm of the 5 cm radius short of the centre)
    rim = SAFE_ROUTE.copy()
    leg = rim[2] - rim[1]
    rim[2] = GOAL - 0.8 * FETCH.goal_radius * leg / np.linalg.norm(leg)
    d.append(SuiteDemo("near-rim-end", t, _polyline(rim, 0.03), "rim end"))
    return d


FAMILIES: Dict[str, Callable[[int], List[SuiteDemo]]] = {"maze2d": maze2d_demos, "fetch": fetch_demos}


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


def run_suite(env: str, planner, demos: List[SuiteDemo], episodes: int, seed: int, folder: Path,
              execution: str, replan_every, metrics: Callable = None, progress: bool = True) -> List[dict]:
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
        plan_fn = planner.plan_fn(handle)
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
    ap.add_argument("--env", required=True, choices=sorted(FAMILIES))
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--artifacts", help="artifact folder (default: the embedded one for --env)")
    ap.add_argument("--only", help="comma-separated demo names (default: all)")
    ap.add_argument("--plan-set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a test-time plan setting, e.g. --plan-set n_candidates=64")
    ap.add_argument("--demo-dir", help="keep the generated demo files here (default: a temporary folder)")
    ap.add_argument("--list", action="store_true", help="list the demos and exit")
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)

    demos = FAMILIES[args.env](args.seed)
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
    from sim_client.evaluate import InProcess

    over = {}
    for item in args.plan_set:
        key, sep, val = item.partition("=")
        if not sep:
            ap.error(f"--plan-set wants FIELD=VALUE, got {item!r}")
        over[key] = json.loads(val)
    planner = InProcess(args.artifacts, args.env, plan_overrides=over or None)
    info = planner.info()
    print(HEADER, flush=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="demo-suite-") as tmp:
        folder = Path(args.demo_dir or tmp)
        folder.mkdir(parents=True, exist_ok=True)
        rows = run_suite(args.env, planner, demos, args.episodes, args.seed, folder, info["execution"],
                         info["replan_every"], progress=not args.quiet)
    print(format_table(rows))
    print(f"({args.episodes} episodes per demo, seed {args.seed}, {time.perf_counter() - t0:.0f} s, "
          f"artifacts {planner.planner.path}, manifest {info['manifest_hash'][:12]})")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"env": args.env, "episodes": args.episodes, "seed": args.seed,
                                               "plan_overrides": over, "planner": info, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
