"""``sim-client eval``: the paper's protocol — one observation-only demo per target, N trials each.

Metrics per target (mean ± std over episodes): Return (sum of rewards over the episode), Steps (to
first reach the goal; the episode length if never), Goal %, and what the world adds
(``World.metrics``: FetchReach's Cost and Failure %). The table's columns and the paper's figures
beside them come from the world's entry (``World.columns``, ``World.paper``).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from sim_client.planners import InProcess, OverZenoh
from sim_client.tables import format_comparison, format_table
from sim_client.worlds import get_world

def _ms(x: np.ndarray) -> Dict[str, float]:
    return {"mean": float(np.mean(x)), "std": float(np.std(x))}


def _rejection(episodes: List[dict]) -> Optional[float]:
    """Share of sampled candidates whose token the mask rejects (None when the planner does not say)."""
    sampled = sum(sum(e["n_sampled"]) for e in episodes)
    return None if sampled == 0 else 1 - sum(sum(e["n_feasible"]) for e in episodes) / sampled


def summarize(env: str, episodes: List[dict]) -> dict:
    """Return, Steps (first arrival), Goal % and the world's metrics of ``episodes``; for a planner's
    episodes (``run_episode``) also its decisions' fallbacks, rejection rate and latency."""
    ret = np.array([e["return"] for e in episodes])
    steps = np.array([e["steps"] for e in episodes])
    goal = np.array([e["goal"] for e in episodes])
    out = {"episodes": len(episodes), "goal_rate": float(goal.mean()),
           "return_mean": float(ret.mean()), "return_std": float(ret.std()),
           "steps_mean": float(steps.mean()), "steps_std": float(steps.std())}
    if "fallbacks" in episodes[0]:
        fb = [f for e in episodes for f in e["fallbacks"]]
        n_dec = max(1, len(fb))
        # decisions taken before the goal was first reached (the ones that decide success)
        fb_pre = [f for e in episodes for f, t in zip(e["fallbacks"], e["plan_t"]) if not e["goal"] or t < e["steps"]]
        out.update({"decisions": len(fb), "fallback_rate": sum(f is not None for f in fb) / n_dec,
                    "fallback_rate_before_goal": sum(f is not None for f in fb_pre) / max(1, len(fb_pre)),
                    "rejection_rate": _rejection(episodes),
                    "plan_ms_p50": float(np.median([m for e in episodes for m in e["plan_ms"]]))})
    world = get_world(env)
    if "loop_breaks" in episodes[0] and world.repeat_action is not None:   # the runner's loop breaking
        lb = np.array([len(e["loop_breaks"]) for e in episodes])
        out.update({"loop_breaks": int(lb.sum()), "loop_break_episodes": int((lb > 0).sum())})
    if world.metrics is not None:
        out.update(world.metrics(episodes))
    return out


def plot_target(env: str, target: str, demo: np.ndarray, episodes: List[dict], out: Path, n_paths: int = 20) -> None:
    world = get_world(env)
    if world.plot_target is not None:
        world.plot_target(target, demo, episodes, out, n_paths=n_paths)


def evaluate(env: str, targets: List[str], episodes: int, planner, seed: int = 0, demo_file: Optional[str] = None,
             execution: str = "open_loop", png_dir: Optional[Path] = None, progress: bool = True,
             publish: bool = False, replan_every: Optional[int] = None, workers: int = 1,
             worker_spec: Optional[dict] = None, tracking: Optional[dict] = None, ray: Optional[str] = None,
             ray_cpus: float = 1.0, ray_gpus: float = 0.0, video_dir: Optional[Path] = None,
             send_goal: bool = True, loop_break: Optional[bool] = None) -> Dict[str, dict]:
    """Episodes ``seed .. seed + episodes - 1`` per target. They run here (``workers`` 1), in
    ``workers`` local processes, or as Ray tasks (``ray``: ``"local"``, ``"auto"``, ``HOST:PORT``;
    ``ray_cpus``/``ray_gpus`` per task), built from ``worker_spec`` (``sim_client.parallel``): the
    same records, and the same table, wherever they run. ``video_dir``: one GIF per episode. A planner
    whose info says ``takes_goal`` is sent the task's goal (the world's ``desired_goal``) unless
    ``send_goal`` is off; it then plans for its demo's last point. ``loop_break``: the runner's rule
    for repeated observations (``sim_client.runner``; None: the world's default)."""
    from tqdm import tqdm

    from shared.protocol import demo_digest
    from sim_client.demos import builtin_demo, load_demo
    from sim_client.runner import run_episode

    results = {}
    info = planner.info()
    needs_demo = bool(info.get("needs_demo", info.get("needs_mask", True)))
    goal = list(get_world(env).spec.goal) if send_goal and info.get("takes_goal") else None
    demos, handles = {}, {}
    for target in targets:
        if demo_file:
            demo = load_demo(demo_file, env)
        elif target in get_world(env).targets or needs_demo:
            demo = builtin_demo(env, target, seed=seed)
        else:      # the source world (a sanity row): a planner that uses no mask needs no demo
            demo = None
        demos[target] = demo
        handles[target] = planner.mask(demo) if demo is not None else (None, 0)
    records: Dict[str, List[dict]] = {}
    remote = [t for t in targets if demos[t] is not None] if workers > 1 or ray is not None else []
    if remote:       # every target's episodes at once, in worker processes or on Ray (sim_client/parallel.py)
        from sim_client.parallel import EpisodePool

        jobs = [{"env": env, "target": t, "seed": seed + i, "demo": demos[t], "execution": execution,
                 "replan_every": replan_every, "tracking": tracking, "plan_goal": goal, "loop_break": loop_break}
                for t in remote for i in range(episodes)]
        with EpisodePool(worker_spec, workers, ray=ray, cpus=ray_cpus, gpus=ray_gpus) as pool, \
                tqdm(total=len(jobs), desc=f"{env} {','.join(remote)}", disable=not progress, mininterval=1.0) as bar:
            out = pool.run(jobs, progress=bar.update)
        for k, t in enumerate(remote):
            records[t] = out[k * episodes:(k + 1) * episodes]
    for target in targets:
        demo = demos[target]
        handle, n_feasible_tokens = handles[target]
        if target in records:
            eps = records[target]
            for i, rec in enumerate(eps if publish else []):
                planner.publish(rec, f"{target}-{i:04d}")
        else:        # a video draws every decision's ranked candidates, where the planner has them
            plan_fn = planner.plan_fn(handle, candidates=video_dir is not None, goal=goal)
            eps = []
            for i in tqdm(range(episodes), desc=f"{env} {target}", disable=not progress, mininterval=1.0):
                pub = (lambda rec, i=i: planner.publish(rec, f"{target}-{i:04d}")) if publish else None
                eps.append(run_episode(env, target, plan_fn, seed=seed + i, execution=execution, publish=pub,
                                       replan_every=replan_every, tracking=tracking, loop_break=loop_break))
        res = summarize(env, eps)
        res["feasible_tokens"] = n_feasible_tokens
        res["demo_points"] = int(len(demo)) if demo is not None else 0
        res["demo_digest"] = demo_digest(np.asarray(demo))[:16] if demo is not None else None
        results[target] = res
        if png_dir is not None and demo is not None:
            plot_target(env, target, demo, eps, Path(png_dir) / f"{env}_{target}.png")
        if video_dir is not None:
            from sim_client.video import write_episode_gif

            for i, rec in enumerate(tqdm(eps, desc=f"{env} {target} video", disable=not progress, mininterval=1.0)):
                write_episode_gif(env, target, rec, Path(video_dir) / f"{env}_{target}_{i:04d}.gif", demo=demo)
    return results


def parse_goal(text: str, env: str) -> np.ndarray:
    """``--goal X,Y[,Z]``: a goal in the world's goal coordinates, checked against its spec."""
    spec = get_world(env).spec
    try:
        g = [float(v) for v in str(text).replace(" ", "").split(",") if v]
    except ValueError:
        raise ValueError(f"--goal {text!r}: expected {spec.goal_dim} comma-separated numbers") from None
    return spec.check_goal(g)


def _goal_rows(env: str, planner_eps: List[dict], expert_eps: List[dict], goal: np.ndarray) -> dict:
    """One goal's row: the planner's summary, the expert's, and their ratios."""
    ours = summarize(env, planner_eps)
    exp = summarize(env, expert_eps)
    row = {"goal": [float(v) for v in goal], "planner": ours, "expert": exp,
           "reachable": exp["goal_rate"] > 0}
    if exp["return_mean"] > 0:
        row["return_ratio"] = ours["return_mean"] / exp["return_mean"]
    if exp["goal_rate"] > 0:
        row["steps_ratio"] = ours["steps_mean"] / exp["steps_mean"]
    return row


def goal_average(rows: List[dict]) -> dict:
    """The average row over goals (reachable ones: the expert gets there): means of the planner's and the
    expert's figures and of the per-goal ratios, and the worst goal rate."""
    ok = [r for r in rows if r["reachable"]] or rows
    out = {"goals": len(rows), "reachable": sum(r["reachable"] for r in rows)}
    for who in ("planner", "expert"):
        keys = [k for k, v in ok[0][who].items() if isinstance(v, float) and (k.endswith("_mean") or k.endswith("_rate"))]
        out[who] = {k: float(np.mean([r[who][k] for r in ok])) for k in keys}
    out["planner"]["goal_rate_min"] = float(min(r["planner"]["goal_rate"] for r in ok))
    for k in ("return_ratio", "steps_ratio"):
        vals = [r[k] for r in ok if k in r]
        if vals:
            out[k] = float(np.mean(vals))
            out[k + "_max" if k == "steps_ratio" else k + "_min"] = float(max(vals) if k == "steps_ratio" else min(vals))
    return out


def evaluate_goals(env: str, targets: List[str], episodes: int, planner, goals: Optional[List[np.ndarray]] = None,
                   n_goals: int = 0, seed: int = 0, goal_seed: int = 0, demo_file: Optional[str] = None,
                   execution: str = "open_loop", progress: bool = True, replan_every: Optional[int] = None,
                   workers: int = 1, worker_spec: Optional[dict] = None, tracking: Optional[dict] = None,
                   send_goal: bool = True, ray: Optional[str] = None, ray_cpus: float = 1.0,
                   ray_gpus: float = 0.0, loop_break: Optional[bool] = None) -> Dict[str, dict]:
    """Many goals: per target, ``goals`` (given) or ``n_goals`` seeded goals of the world's sampler
    (``World.sample_goals``). Each goal gets a demo the world's controller drives there through the
    target's open route (``World.goal_demo``; ``demo_file`` instead, for one given goal), ``episodes``
    seeded episodes with that goal as the episode's goal (success, return, first arrival count against
    it) and as the request's goal (a planner whose info says ``takes_goal``, unless ``send_goal`` is
    off), and as many episodes of the route-knowing expert to it (``World.goal_policy``), the reference.
    Returns ``{target: {"goals": [row per goal], "average": {...}}}``."""
    from tqdm import tqdm

    from sim_client.demos import load_demo
    from sim_client.runner import make_world, run_episode, run_policy

    world = get_world(env)
    missing = [f for f in ("goal_demo", "goal_policy") + (() if goals else ("sample_goals",))
               if getattr(world, f) is None]
    if missing:
        raise ValueError(f"{env} does not support goals other than its task's (its world entry has no "
                         f"{', '.join(missing)})")
    info = planner.info()
    takes = bool(info.get("takes_goal")) and send_goal
    pool = None
    if workers > 1 or ray is not None:
        from sim_client.parallel import EpisodePool

        pool = EpisodePool(worker_spec, workers, ray=ray, cpus=ray_cpus, gpus=ray_gpus)
    world.register()
    out: Dict[str, dict] = {}
    try:
        for target in targets:
            world.check_target(target)
            tgoals = [np.asarray(g, dtype=np.float64) for g in goals] if goals else \
                list(np.asarray(world.sample_goals(target, n_goals, goal_seed), dtype=np.float64))
            rows = []
            sim = make_world(env, target)
            try:
                bar = tqdm(total=len(tgoals) * episodes, desc=f"{env} {target} goals", disable=not progress,
                           mininterval=1.0)
                for g in tgoals:
                    demo = load_demo(demo_file, env) if demo_file else np.asarray(world.goal_demo(target, g, seed=seed))
                    handle, n_tok = planner.mask(demo)
                    goal = [float(v) for v in g]
                    if pool is not None:
                        eps = pool.run([{"env": env, "target": target, "seed": seed + i, "demo": demo,
                                         "execution": execution, "replan_every": replan_every, "tracking": tracking,
                                         "goal": goal, "plan_goal": goal if takes else None,
                                         "loop_break": loop_break}
                                        for i in range(episodes)], progress=bar.update)
                    else:
                        plan_fn = planner.plan_fn(handle, goal=goal) if takes else planner.plan_fn(handle)
                        eps = []
                        for i in range(episodes):
                            eps.append(run_episode(env, target, plan_fn, seed=seed + i, execution=execution,
                                                   replan_every=replan_every, tracking=tracking, goal=goal, world=sim,
                                                   loop_break=loop_break))
                            bar.update(1)
                    expert = [run_policy(env, target, world.goal_policy(target, g), seed=seed + i, goal=goal, world=sim)
                              for i in range(episodes)]
                    row = _goal_rows(env, eps, expert, g)
                    row.update(feasible_tokens=n_tok, demo_points=int(len(demo)))
                    rows.append(row)
                bar.close()
            finally:
                sim.close()
            out[target] = {"goals": rows, "average": goal_average(rows)}
    finally:
        if pool is not None:
            pool.close()
    return out


def format_goal_table(env: str, results: Dict[str, dict]) -> str:
    """Per target: one row per goal (the planner's Goal / Return / Steps and the world's other rates,
    the expert's Return / Steps, their ratios) and the average over the reachable goals."""
    world = get_world(env)
    extra = [c for c in world.columns if c.kind == "percent" and c.key != "goal_rate"]
    lines = []
    for target, res in results.items():
        rows = res["goals"]
        gw = max(len(_fmt_goal(r["goal"])) for r in rows) + 2
        hdr = (f"{target + ' goal':<{gw}}{'Goal':>6}" + "".join(f"{c.title:>9}" for c in extra)
               + f"{'Return':>9}{'Steps':>8}   | expert{'Return':>8}{'Steps':>8}   | return/exp  steps/exp")
        lines += [hdr, "-" * len(hdr)]
        for r in rows + [None]:
            if r is None:
                a = res["average"]
                p, e = a["planner"], a["expert"]
                name = f"average ({a['reachable']}/{a['goals']})"
                rr, sr = a.get("return_ratio"), a.get("steps_ratio")
                lines.append("-" * len(hdr))
            else:
                p, e = r["planner"], r["expert"]
                name = _fmt_goal(r["goal"]) + ("" if r["reachable"] else " *")
                rr, sr = r.get("return_ratio"), r.get("steps_ratio")
            lines.append(f"{name:<{gw}}{p['goal_rate'] * 100:>5.0f}%" + "".join(f"{p[c.key] * 100:>8.0f}%" for c in extra)
                         + f"{p['return_mean']:>9.1f}{p['steps_mean']:>8.1f}   |       {e['return_mean']:>8.1f}"
                         f"{e['steps_mean']:>8.1f}   | {'-' if rr is None else f'{rr:.2f}':>10} "
                         f"{'-' if sr is None else f'{sr:.2f}':>10}")
        a = res["average"]
        lines.append(f"worst goal {a['planner']['goal_rate_min'] * 100:.0f}%"
                     + (f", worst steps/exp {a['steps_ratio_max']:.2f}" if "steps_ratio_max" in a else "")
                     + ("; * = the expert never gets there (left out of the average)" if a["reachable"] < a["goals"] else ""))
        lines.append("")
    return "\n".join(lines).rstrip()


def _fmt_goal(g) -> str:
    return "(" + ", ".join(f"{v:.2f}" for v in g) + ")"


def planner_host(info: dict, in_process: bool) -> dict:
    """Where the planner ran (``shared.hostinfo``): this process's CPU in-process, the server's (its
    info reply) over Zenoh; with the dtype its sampler used."""
    from shared.hostinfo import host_info

    host = host_info() if in_process else dict(info.get("host") or {"cpu": "unknown (the server did not say)",
                                                                       "isa": "unknown"})
    host["dtype"] = info.get("sample_dtype", "float32")
    return host


def add_parser(sub) -> None:
    from shared.cliargs import HelpFormatter
    from shared.zenoh_config import add_zenoh_arguments
    from sim_client.worlds import world_names

    e = sub.add_parser("eval", help="evaluate a planner on target worlds (paper protocol)",
                       description=__doc__, formatter_class=HelpFormatter)
    e.add_argument("--env", choices=world_names(), required=True, help="the world")
    e.add_argument("--targets", help="comma-separated (default: all targets of the env)")
    e.add_argument("--episodes", type=int, default=100, help="episodes per target")
    e.add_argument("--demo", help="a demo file to use instead of the built-in demo")
    e.add_argument("--map", help="a world built from a map (--env maze): the map file or named layout its "
                                 "data was collected on")
    e.add_argument("--seed", type=int, default=0, help="episode i of a target runs with seed SEED + i")
    e.add_argument("--in-process", action="store_true", help="load the planner here instead of using Zenoh")
    e.add_argument("--artifacts", help="artifact folder for --in-process (default: the embedded one)")
    e.add_argument("--run", default=None, help="run id used in the published key expressions (default: a fresh one)")
    # (the older spelling of --set plan.n_candidates=N, kept for scripts; not in --help: one name per concept)
    e.add_argument("--n-candidates", type=int, default=None, help=argparse.SUPPRESS)
    e.add_argument("--execution", choices=["track", "open_loop"], default=None,
                   help="how an option is executed (default: the artifact's plan.execution)")
    e.add_argument("--replan-every", type=int, default=None,
                   help="steps of each option executed before the next decision (default: the artifact's plan.replan_every)")
    e.add_argument("--no-loop-break", action="store_true",
                   help="worlds with deterministic dynamics (visualnav): do not break loops (by default, at a "
                        "decision whose observation repeats an earlier one exactly, the runner takes one random "
                        "action first; see sim_client/runner.py)")
    e.add_argument("--set", action="append", metavar="plan.FIELD=VALUE", default=[], dest="overrides",
                   help="override a test-time setting, e.g. --set plan.max_rounds=2 (repeatable). In-process any "
                        "plan field; over Zenoh the fields a request carries (plan.n_candidates), the others with "
                        "'planner-server --set' (default: none)")
    e.add_argument("--workers", type=int, default=1,
                   help="episodes in N local processes (same table as 1); with --ray and no ADDRESS: "
                        "the local Ray instance's CPUs")
    from sim_client.cluster import add_ray_arguments

    add_ray_arguments(e, "episodes")
    e.add_argument("--methods", help="compare methods (comma-separated, or 'all'), in-process: the paper's Table 1/2 "
                                     "layout; artifacts from --artifacts-root/<env>/<method> (or the embedded ones)")
    e.add_argument("--artifacts-root", default="artifacts", help="with --methods: where each method's folder is")
    e.add_argument("--goal", metavar="X,Y[,Z]",
                   help="one goal in the world's goal coordinates (its spec's goal dims): the episodes' goal, the "
                        "demo driven there (unless --demo), the planner's goal; the table beside the expert's")
    e.add_argument("--goals", type=int, metavar="K", default=0,
                   help="K seeded goals per target from the world's sampler, each with its own demo and the "
                        "route-knowing expert; one table row per goal and the average")
    e.add_argument("--goal-seed", type=int, default=0, help="with --goals: the sampler's seed")
    e.add_argument("--no-goal", action="store_true",
                   help="send the planner no goal (one whose info says takes_goal then plans for its demo's last "
                        "point); the episodes keep theirs")
    e.add_argument("--json", help="write the results JSON here (atomically; '{run}' in the path becomes the run id)")
    e.add_argument("--merge-into", metavar="FILE",
                   help="also merge this run into the table in FILE (locked, atomic; several clients may share it)")
    e.add_argument("--png-dir", default="eval_png",
                   help="folder for one PNG per target ('{run}' becomes the run id; '' for none)")
    e.add_argument("--video", metavar="DIR", default=None,
                   help="write one animated GIF per episode here (trail, executed option, candidates; "
                        "drawn from the world's geometry; default: none)")
    e.add_argument("--quiet", action="store_true", help="no progress bars")
    e.add_argument("--print-config", action="store_true",
                   help="print the resolved configuration as JSON and exit (loads no planner, opens no session)")
    add_zenoh_arguments(e, wait=10.0, wait_help="seconds to wait for a router and a live planner")
    e.set_defaults(func=_eval_cmd)


def plan_overrides(items) -> dict:
    """``--set plan.FIELD=VALUE`` items -> the plan overrides of the loaded planner (``shared.overrides``)."""
    from shared.overrides import plan_overrides as parse

    return parse(items)


def method_artifacts(env: str, method: str, root: Path, target: Optional[str] = None) -> Optional[Path]:
    """Where a method's artifact folder for ``env`` is: ``ROOT/<env>/<method>/<target>`` (a method
    trained per target, from that target's data or demo), ``ROOT/<env>/<method>``, or the embedded one."""
    from planner_server.methods import embedded_artifacts, artifact_method

    path = Path(root) / env / method
    if target is not None and (path / target / "manifest.json").is_file():
        return path / target
    if (path / "manifest.json").is_file():
        return path
    for p in embedded_artifacts():
        if p.name == env and artifact_method(p) == method:
            return p
    return None


def _compare_cmd(args) -> int:
    """``sim-client eval --methods ...``: every method in-process on the same targets, seeds and demos."""
    from planner_server.methods import method_names

    if not args.in_process:
        raise ValueError("--methods compares methods loaded here: add --in-process")
    if args.artifacts:
        raise ValueError("--methods finds each method's artifacts under --artifacts-root; drop --artifacts")
    world = get_world(args.env)
    targets = args.targets.split(",") if args.targets else list(world.targets)
    for t in targets:
        world.check_target(t)
    if args.methods == "all":      # the methods of the world's paper table (every method if it has none)
        methods = [m for m in method_names() if m in world.paper or not world.paper]
    else:
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in method_names()]
    if unknown:
        raise ValueError(f"unknown method(s) {', '.join(unknown)}; known: {', '.join(method_names())}")
    by_method, missing, infos = {}, {}, {}
    t0 = time.perf_counter()
    for m in methods:
        for t in targets:          # a method trained per target has one folder per target
            path = method_artifacts(args.env, m, Path(args.artifacts_root), t)
            if path is None:
                missing[m] = Path(args.artifacts_root) / args.env / m
                by_method.pop(m, None)
                break
            over = plan_overrides(args.overrides) or None
            planner = InProcess(str(path), args.env, args.n_candidates, plan_overrides=over)
            info = planner.info()
            infos.setdefault(m, {})[t] = {**info, "artifacts": str(path)}
            from sim_client.parallel import worker_spec

            spec = worker_spec(in_process=True, env=args.env, n_candidates=args.n_candidates, artifacts=str(path),
                               plan_overrides=over, device="cuda" if args.ray_gpus > 0 else "cpu")
            try:
                by_method.setdefault(m, {}).update(evaluate(
                    args.env, [t], args.episodes, planner, seed=args.seed, demo_file=args.demo,
                    execution=args.execution or info.get("execution", "open_loop"),
                    png_dir=Path(args.png_dir) / m if args.png_dir else None, progress=not args.quiet,
                    replan_every=args.replan_every or info.get("replan_every"), tracking=info.get("tracking"),
                    workers=args.workers, worker_spec=spec, ray=args.ray, ray_cpus=args.ray_cpus,
                    ray_gpus=args.ray_gpus, video_dir=Path(args.video) / m if args.video else None,
                    loop_break=_loop_break(args)))
            finally:
                planner.close()
    for m, p in missing.items():
        print(f"{m}: no artifacts at {p}; train them with: mstt-train --method {m} --data DATA --out {p} "
              f"(see mstt-train --method {m} --help; a method trained per target has one folder per target, "
              f"{p}/<target>; benchmarks/train_baselines.sh trains every baseline)")
    if not by_method:
        return 1
    from shared.hostinfo import describe, host_info

    host = host_info()
    dtypes = sorted({i.get("sample_dtype") for t in infos.values() for i in t.values() if i.get("sample_dtype")})
    print(format_comparison(args.env, by_method))
    print(f"(planners on {describe(host)}; sampling dtype {', '.join(dtypes) or 'n/a'})")
    print(f"({args.episodes} episodes per target and method, seed {args.seed}, in-process, "
          f"{time.perf_counter() - t0:.1f} s)")
    if args.json:
        from sim_client.results import write_json_atomic

        write_json_atomic(args.json.replace("{run}", args.run or "compare"), {args.env: by_method, "meta": {
            "episodes": args.episodes, "seed": args.seed, "missing": sorted(missing), "planners": infos,
            "host": host}})
    return 0 if not missing else 3


def zenoh_plan_settings(over: dict, n_candidates: Optional[int]) -> Optional[int]:
    """Over Zenoh, ``--set plan.FIELD=VALUE`` travels per request where the protocol carries FIELD
    (``n_candidates``); any other field is a setting of the server's planner (a one-line error)."""
    from shared.overrides import PER_REQUEST_PLAN_FIELDS

    other = sorted(set(over) - set(PER_REQUEST_PLAN_FIELDS))
    if other:
        sets = " ".join(f"--set plan.{k}={json.dumps(over[k])}" for k in other)
        raise ValueError(f"--set plan.{other[0]}: a plan request carries only {', '.join(PER_REQUEST_PLAN_FIELDS)}; "
                         f"start the server with 'planner-server {sets}' (or evaluate with --in-process)")
    if "n_candidates" in over:
        v = over["n_candidates"]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"--set plan.n_candidates: want a positive integer, got {json.dumps(v)}")
        if n_candidates is not None and n_candidates != v:
            raise ValueError(f"--n-candidates {n_candidates} and --set plan.n_candidates={v} disagree")
        n_candidates = v
    return n_candidates


def _loop_break(args) -> Optional[bool]:
    """``run_episode(loop_break=...)`` for ``--no-loop-break``: off, or the world's default."""
    return False if args.no_loop_break else None


def eval_config(args) -> dict:
    """The resolved settings of one ``sim-client eval`` (what ``--print-config`` prints)."""
    from shared.zenoh_config import config_from_args, config_summary, zenoh_settings

    world = get_world(args.env)
    over = plan_overrides(args.overrides)
    n_candidates = args.n_candidates
    if not args.in_process:
        n_candidates = zenoh_plan_settings(over, n_candidates)
    out = {"program": "sim-client eval", "env": args.env,
           "targets": args.targets.split(",") if args.targets else list(world.targets),
           "episodes": args.episodes, "seed": args.seed, "demo": args.demo,
           "transport": "in-process" if args.in_process else "zenoh",
           "n_candidates": n_candidates, "execution": args.execution or "the artifact's plan.execution",
           "replan_every": args.replan_every or "the artifact's plan.replan_every",
           "workers": args.workers, "run": args.run, "json": args.json, "png_dir": args.png_dir or None,
           "methods": args.methods, "goal": args.goal, "goals": args.goals, "goal_seed": args.goal_seed,
           "send_goal": not args.no_goal, "loop_break": not args.no_loop_break}
    if args.in_process:
        out["plan_overrides"] = over
        if args.methods:
            out["artifacts_root"] = args.artifacts_root
        else:
            out["artifacts"] = args.artifacts or next(
                (str(p) for p in _embedded() if p.name == args.env), None)
    else:
        out["per_request"] = {"n_candidates": n_candidates}
        out["zenoh"] = {**zenoh_settings(args),
                        "resolved": config_summary(config_from_args(args, default_mode="client"))}
    return out


def _embedded():
    try:
        from planner_server.methods import embedded_artifacts
    except ImportError:             # the client role: no planner here
        return []
    return list(embedded_artifacts())


def _where(zs: dict) -> str:
    """Where an over-Zenoh run connected, for its closing line."""
    eps = ", ".join(zs.get("connect") or [])
    if zs.get("config"):
        return f"{eps} ({zs['config']})" if eps else zs["config"]
    return eps or "tcp/127.0.0.1:7447"


def _eval_cmd(args) -> int:
    if args.map:
        from sim_client.worlds import configure_world

        configure_world(args.env, args.map)
    if args.print_config:
        from shared.cliargs import print_config

        return print_config(eval_config(args))
    if args.methods:
        return _compare_cmd(args)
    world = get_world(args.env)
    targets = args.targets.split(",") if args.targets else list(world.targets)
    for t in targets:
        if t not in world.env_ids or (t not in world.targets and not args.in_process):
            world.check_target(t)    # the source world is allowed in-process (a sanity row for mask-free planners)
    from shared.zenoh_config import zenoh_settings
    from sim_client.remote import default_run_id
    from sim_client.results import fill_run

    run = args.run or default_run_id()
    json_path, png_dir = fill_run(args.json, run), fill_run(args.png_dir, run)
    over = plan_overrides(args.overrides)
    n_candidates = args.n_candidates
    zs = zenoh_settings(args)
    if args.in_process:
        planner = InProcess(args.artifacts, args.env, n_candidates, plan_overrides=over or None)
    else:
        n_candidates = zenoh_plan_settings(over, n_candidates)
        planner = OverZenoh(args.env, zs, n_candidates, run)
    try:
        info = planner.info()
        execution = args.execution or info.get("execution", "open_loop")
        replan_every = args.replan_every or info.get("replan_every")
        t0 = time.perf_counter()
        from sim_client.parallel import worker_spec

        spec = worker_spec(in_process=args.in_process, env=args.env, n_candidates=n_candidates,
                           artifacts=args.artifacts, plan_overrides=over if args.in_process else None,
                           zenoh=zs, manifest_hash=None if args.in_process else planner.remote.manifest_hash,
                           device="cuda" if args.ray_gpus > 0 else "cpu")
        if args.goal or args.goals:
            results = evaluate_goals(args.env, targets, args.episodes, planner,
                                     goals=[parse_goal(args.goal, args.env)] if args.goal else None,
                                     n_goals=args.goals, seed=args.seed, goal_seed=args.goal_seed, demo_file=args.demo,
                                     execution=execution, progress=not args.quiet, replan_every=replan_every,
                                     workers=args.workers, worker_spec=spec, tracking=info.get("tracking"),
                                     send_goal=not args.no_goal, ray=args.ray, ray_cpus=args.ray_cpus,
                                     ray_gpus=args.ray_gpus, loop_break=_loop_break(args))
        else:
            results = evaluate(args.env, targets, args.episodes, planner, seed=args.seed, demo_file=args.demo,
                               execution=execution, png_dir=Path(png_dir) if png_dir else None,
                               progress=not args.quiet, publish=not args.in_process,
                               replan_every=replan_every, workers=args.workers, worker_spec=spec,
                               tracking=info.get("tracking"), ray=args.ray, ray_cpus=args.ray_cpus,
                               ray_gpus=args.ray_gpus, video_dir=Path(args.video) if args.video else None,
                               send_goal=not args.no_goal, loop_break=_loop_break(args))
        wall = time.perf_counter() - t0
    finally:
        planner.close()
    from shared.hostinfo import describe

    host = planner_host(info, args.in_process)
    if args.goal or args.goals:
        print(format_goal_table(args.env, results))
        print(f"(planner on {describe(host)})")
        sent = "the goal sent to the planner" if info.get("takes_goal") and not args.no_goal else \
            "the planner plans from the demo alone (it takes no goal)" if not info.get("takes_goal") else "no goal sent"
        print(f"({args.episodes} episodes per goal, seed {args.seed}, "
              f"{'goal ' + args.goal if args.goal else f'{args.goals} goals per target (seed {args.goal_seed})'}; "
              f"{sent}; {'in-process' if args.in_process else 'over Zenoh ' + _where(zs)}, {wall:.1f} s)")
        if json_path:
            from sim_client.results import write_json_atomic

            write_json_atomic(json_path, {args.env: results, "meta": {
                "run": run, "episodes": args.episodes, "seed": args.seed, "goal_seed": args.goal_seed,
                "goals": args.goals, "goal": args.goal, "sent_goal": bool(info.get("takes_goal")) and not args.no_goal,
                "execution": execution, "replan_every": replan_every,
                "transport": "in-process" if args.in_process else "zenoh", "planner": info,
                "wall_s": round(wall, 3), "host": host}})
        return 0
    print(format_table(args.env, results, method=info.get("method", "mstt")))
    print(f"(planner on {describe(host)})")
    lb = {t: r for t, r in results.items() if "loop_breaks" in r}      # worlds with the rule (summarize)
    if lb:
        print("(loop breaks, random first actions at repeated observations: " + ", ".join(
            f"{t} {r['loop_breaks']} in {r['loop_break_episodes']} of {r['episodes']} episodes" for t, r in lb.items())
            + ("; off" if args.no_loop_break else "") + ")")
    print(f"({args.episodes} episodes per target, seed {args.seed}, execution {execution}, "
          f"replan every {replan_every or 'H'} steps, "
          f"{'in-process' if args.in_process else 'over Zenoh ' + _where(zs)}, {wall:.1f} s; "
          f"{'PNGs in ' + png_dir if png_dir else 'no PNGs'})")
    doc = {args.env: results, "meta": {
        "run": run, "episodes": args.episodes, "seed": args.seed, "execution": execution,
        "replan_every": replan_every, "n_candidates": args.n_candidates, "demo": _demo_label(args.demo, args.env),
        "loop_break": world.repeat_action is not None and not args.no_loop_break,
        "transport": "in-process" if args.in_process else "zenoh", "planner": info,
        "workers": args.workers, "ray": args.ray, "wall_s": round(wall, 3), "host": host}}
    from sim_client.results import merge_into, write_json_atomic

    if json_path:
        write_json_atomic(json_path, doc)
    if args.merge_into:
        merged = merge_into(fill_run(args.merge_into, run), doc)
        print(f"(merged into {fill_run(args.merge_into, run)}: {len(merged['meta']['runs'])} run(s))")
    return 0


def _demo_label(demo_file: Optional[str], env: str) -> str:
    """What a run's demo was, for merging runs: the built-in one, or a file's content hash."""
    if not demo_file:
        return "builtin"
    from shared.protocol import demo_digest
    from sim_client.demos import load_demo

    return "file:" + demo_digest(load_demo(demo_file, env))[:16]
