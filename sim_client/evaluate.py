"""``sim-client eval``: the paper's protocol — one observation-only demo per target, N trials each.

Metrics per target (mean ± std over episodes): Return (sum of rewards over the episode), Steps (to
first reach the goal; the episode length if never), Goal %, and what the world adds
(``World.metrics``: FetchReach's Cost and Failure %). The table's columns and the paper's figures
beside them come from the world's entry (``World.columns``, ``World.paper``).
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Dict, List, NamedTuple, Optional

import numpy as np

from sim_client.worlds import get_world

class DemoMask(NamedTuple):
    """A mask with the planner's per-demo guide (in-process handle)."""
    mask: np.ndarray
    guide: np.ndarray


class InProcess:
    """The planner loaded in this process (torch imported here, on demand)."""

    def __init__(self, artifacts: Optional[str], env: str, n_candidates: Optional[int] = None,
                 plan_overrides: Optional[dict] = None):
        import torch

        from planner_server.methods import embedded_artifacts, load_planner

        torch.set_num_threads(1)        # measured fastest for one planner on 2 cores

        if artifacts is None:
            found = [p for p in embedded_artifacts() if p.name == env]
            if not found:
                raise FileNotFoundError(f"no embedded artifacts for {env}; pass --artifacts DIR (from mstt-train)")
            artifacts = str(found[0])
        self.planner = load_planner(artifacts, plan_overrides=plan_overrides)
        if self.planner.spec.name != env:
            raise ValueError(f"{artifacts} holds {self.planner.spec.name} artifacts, not {env}")
        self.n_candidates = n_candidates

    def info(self) -> dict:
        return self.planner.info()

    def mask(self, demo: np.ndarray):
        """(handle, feasible tokens): the handle is the mask, with the planner's per-demo guide when it
        keeps one (``demo_guide``: what the service's mask cache holds beside the mask)."""
        m = self.planner.infer_mask(demo)
        fn = getattr(self.planner, "demo_guide", None)
        guide = fn(demo) if callable(fn) else None
        return (m if guide is None else DemoMask(m, guide)), int(m.sum())

    def plan_fn(self, handle):
        if isinstance(handle, DemoMask):
            return lambda state, seed: self.planner.plan(state, handle.mask, seed=seed, n_candidates=self.n_candidates,
                                                         guide=handle.guide)
        return lambda state, seed: self.planner.plan(state, handle, seed=seed, n_candidates=self.n_candidates)

    def close(self):
        pass


class OverZenoh:
    """A planner server reached over Zenoh (sim_client.remote.RemotePlanner)."""

    def __init__(self, env: str, connect: str, timeout: float, n_candidates: Optional[int], run: str,
                 prefix: str = "mstt"):
        from sim_client.remote import RemotePlanner

        self.remote = RemotePlanner(env=env, connect=[connect], prefix=prefix, run_id=run, wait_s=timeout)
        self.n_candidates = n_candidates

    def info(self) -> dict:
        return self.remote.info()

    def mask(self, demo: np.ndarray):
        self.remote.publish_demo(demo)      # its own demo id (a content hash); trajectories name it
        mask_id, feasible = self.remote.infer_mask(demo)
        return mask_id, len(feasible)

    def plan_fn(self, handle):
        return lambda state, seed: self.remote.plan(state, mask_id=handle, seed=seed,
                                                    n_candidates=self.n_candidates)

    def publish(self, rec: dict, episode: str) -> None:
        self.remote.publish_traj(episode, {k: rec[k] for k in ("states", "actions", "rewards")})

    def close(self):
        self.remote.close()


def _ms(x: np.ndarray) -> Dict[str, float]:
    return {"mean": float(np.mean(x)), "std": float(np.std(x))}


def _rejection(episodes: List[dict]) -> Optional[float]:
    """Share of sampled candidates whose token the mask rejects (None when the planner does not say)."""
    sampled = sum(sum(e["n_sampled"]) for e in episodes)
    return None if sampled == 0 else 1 - sum(sum(e["n_feasible"]) for e in episodes) / sampled


def summarize(env: str, episodes: List[dict]) -> dict:
    ret = np.array([e["return"] for e in episodes])
    steps = np.array([e["steps"] for e in episodes])
    goal = np.array([e["goal"] for e in episodes])
    fb = [f for e in episodes for f in e["fallbacks"]]
    n_dec = max(1, len(fb))
    # decisions taken before the goal was first reached (the ones that decide success)
    fb_pre = [f for e in episodes for f, t in zip(e["fallbacks"], e["plan_t"]) if not e["goal"] or t < e["steps"]]
    out = {"episodes": len(episodes), "goal_rate": float(goal.mean()),
           "return_mean": float(ret.mean()), "return_std": float(ret.std()),
           "steps_mean": float(steps.mean()), "steps_std": float(steps.std()),
           "decisions": len(fb), "fallback_rate": sum(f is not None for f in fb) / n_dec,
           "fallback_rate_before_goal": sum(f is not None for f in fb_pre) / max(1, len(fb_pre)),
           "rejection_rate": _rejection(episodes),
           "plan_ms_p50": float(np.median([m for e in episodes for m in e["plan_ms"]]))}
    world = get_world(env)
    if world.metrics is not None:
        out.update(world.metrics(episodes))
    return out


def _cell(col, r: dict) -> str:
    if col.kind == "percent":
        return f"{r[col.key] * 100:.0f}%"
    return f"{r[col.key + '_mean']:.2f}±{r[col.key + '_std']:.2f}"


def format_table(env: str, results: Dict[str, dict], method: str = "mstt") -> str:
    """The world's table (its columns, the Steps floor where it has one) with the paper's figures beside."""
    world = get_world(env)
    cols = world.columns
    widths = [18 if c.kind == "mean_std" else 8 for c in cols]
    paper = world.paper.get(method, {})
    hdr = f"{'target':<8}" + "".join(f"{c.title:>{w}}" for c, w in zip(cols, widths))
    if world.floors:
        hdr += f"{'floor':>7}"
    hdr += f"   | paper {method.upper()}: " + " / ".join(c.title for c in cols)
    lines = [hdr, "-" * len(hdr)]
    for t, r in results.items():
        row = f"{t:<8}" + "".join(f"{_cell(c, r):>{w}}" for c, w in zip(cols, widths))
        if world.floors:
            row += f"{world.floors.get(t, 0):>7}"
        p = paper.get(t, {})
        row += "   | " + " / ".join(p.get(c.title, "-") for c in cols)
        lines.append(row)
    return "\n".join(lines)


def average(results: Dict[str, dict]) -> dict:
    """The mean over targets of every per-target mean and rate (the paper's "Average" column)."""
    keys = [k for k, v in next(iter(results.values())).items()
            if isinstance(v, float) and (k.endswith("_mean") or k.endswith("_rate"))]
    out = {k: float(np.mean([r[k] for r in results.values()])) for k in keys}
    out.update({k[:-5] + "_std": float("nan") for k in keys if k.endswith("_mean")})
    return out


def format_comparison(env: str, by_method: Dict[str, Dict[str, dict]]) -> str:
    """The paper's comparison (Tables 1 and 2): one block per target and the average, a row per
    method, each cell ours with the paper's figure in brackets."""
    world = get_world(env)
    cols = world.columns
    targets = list(next(iter(by_method.values())))
    lines = []
    for t in targets + (["Average"] if len(targets) > 1 else []):
        hdr = f"{world.name} {t:<10}" + "".join(f"{c.title:>30}" for c in cols)
        lines += [hdr, "-" * len(hdr)]
        for m, res in by_method.items():
            r = average(res) if t == "Average" else res[t]
            paper = world.paper.get(m, {}).get(t, {})
            cells = []
            for c in cols:
                ours = _cell(c, r).replace("±nan", "")
                cells.append(f"{ours} ({paper.get(c.title, '-')})")
            lines.append(f"{m:<{len(world.name) + 11}}" + "".join(f"{x:>30}" for x in cells))
        lines.append("")
    lines.append("each cell: measured here (the paper's figure)")
    return "\n".join(lines)


def plot_target(env: str, target: str, demo: np.ndarray, episodes: List[dict], out: Path, n_paths: int = 20) -> None:
    world = get_world(env)
    if world.plot_target is not None:
        world.plot_target(target, demo, episodes, out, n_paths=n_paths)


def evaluate(env: str, targets: List[str], episodes: int, planner, seed: int = 0, demo_file: Optional[str] = None,
             execution: str = "open_loop", png_dir: Optional[Path] = None, progress: bool = True,
             publish: bool = False, replan_every: Optional[int] = None, workers: int = 1,
             worker_spec: Optional[dict] = None, tracking: Optional[dict] = None) -> Dict[str, dict]:
    from tqdm import tqdm

    from sim_client.demos import builtin_demo, load_demo
    from sim_client.runner import run_episode

    results, records = {}, {}
    pool = None
    if workers > 1:                     # episodes in worker processes (sim_client/parallel.py)
        from sim_client.parallel import EpisodePool

        pool = EpisodePool(worker_spec, workers)
    needs_mask = bool(planner.info().get("needs_mask", True))
    for target in targets:
        if demo_file:
            demo = load_demo(demo_file, env)
        elif target in get_world(env).targets or needs_mask:
            demo = builtin_demo(env, target, seed=seed)
        else:      # the source world (a sanity row): a planner that uses no mask needs no demo
            demo = None
        handle, n_feasible_tokens = planner.mask(demo) if demo is not None else (None, 0)
        plan_fn = planner.plan_fn(handle)
        eps = []
        if pool is not None and demo is not None:
            with tqdm(total=episodes, desc=f"{env} {target}", disable=not progress, mininterval=1.0) as bar:
                eps = pool.run([{"env": env, "target": target, "seed": seed + i, "demo": demo, "execution": execution,
                                 "replan_every": replan_every, "tracking": tracking} for i in range(episodes)],
                               progress=bar.update)
            for i, rec in enumerate(eps if publish else []):
                planner.publish(rec, f"{target}-{i:04d}")
        for i in tqdm(range(episodes if pool is None or demo is None else 0), desc=f"{env} {target}", disable=not progress,
                      mininterval=1.0):
            pub = (lambda rec, i=i: planner.publish(rec, f"{target}-{i:04d}")) if publish else None
            eps.append(run_episode(env, target, plan_fn, seed=seed + i, execution=execution, publish=pub,
                                   replan_every=replan_every, tracking=tracking))
        res = summarize(env, eps)
        res["feasible_tokens"] = n_feasible_tokens
        res["demo_points"] = int(len(demo)) if demo is not None else 0
        results[target] = res
        records[target] = eps
        if png_dir is not None and demo is not None:
            plot_target(env, target, demo, eps, Path(png_dir) / f"{env}_{target}.png")
    if pool is not None:
        pool.close()
    return results


def add_parser(sub) -> None:
    from sim_client.worlds import world_names

    e = sub.add_parser("eval", help="evaluate a planner on target worlds (paper protocol)")
    e.add_argument("--env", choices=world_names(), required=True)
    e.add_argument("--targets", help="comma-separated (default: all targets of the env)")
    e.add_argument("--episodes", type=int, default=100)
    e.add_argument("--demo", help="a demo file to use instead of the built-in demo")
    e.add_argument("--map", help="a world built from a map (--env maze): the map file or named layout its "
                                 "data was collected on")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--in-process", action="store_true", help="load the planner here instead of using Zenoh")
    e.add_argument("--artifacts", help="artifact folder for --in-process (default: the embedded one)")
    e.add_argument("--connect", default="tcp/127.0.0.1:7447", help="Zenoh endpoint of a router or server")
    e.add_argument("--prefix", default="mstt")
    e.add_argument("--wait", type=float, default=10.0, help="seconds to wait for a live planner")
    e.add_argument("--run", default=None, help="run id used in the published key expressions")
    e.add_argument("--n-candidates", type=int, default=None)
    e.add_argument("--execution", choices=["track", "open_loop"], default=None,
                   help="how an option is executed (default: the artifact's plan.execution)")
    e.add_argument("--replan-every", type=int, default=None,
                   help="steps of each option executed before the next decision (default: the artifact's plan.replan_every)")
    e.add_argument("--set", action="append", metavar="plan.FIELD=VALUE", default=[], dest="overrides",
                   help="with --in-process: override a test-time setting, e.g. --set plan.max_rounds=2")
    e.add_argument("--workers", type=int, default=1, help="episodes in N processes (same table as 1)")
    e.add_argument("--methods", help="compare methods (comma-separated, or 'all'), in-process: the paper's Table 1/2 "
                                     "layout; artifacts from --artifacts-root/<env>/<method> (or the embedded ones)")
    e.add_argument("--artifacts-root", default="artifacts", help="with --methods: where each method's folder is")
    e.add_argument("--json", help="write the results JSON here")
    e.add_argument("--png-dir", default="eval_png", help="folder for one PNG per target")
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=_eval_cmd)


def plan_overrides(items) -> dict:
    """``--set plan.FIELD=VALUE`` items -> the plan overrides of the loaded planner (test-time settings only)."""
    from shared.overrides import OverrideError, parse_overrides

    over = {}
    for key, val in parse_overrides(items).items():
        section, _, field = key.partition(".")
        if section != "plan" or "." in field:
            raise OverrideError(f"--set {key}: only test-time settings (plan.FIELD) can change at evaluation; "
                                f"retrain with 'mstt-train --set {key}=...' for the others")
        over[field] = val
    return over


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
                               plan_overrides=over)
            try:
                by_method.setdefault(m, {}).update(evaluate(
                    args.env, [t], args.episodes, planner, seed=args.seed, demo_file=args.demo,
                    execution=args.execution or info.get("execution", "open_loop"),
                    png_dir=Path(args.png_dir) / m if args.png_dir else None, progress=not args.quiet,
                    replan_every=args.replan_every or info.get("replan_every"), tracking=info.get("tracking"),
                    workers=args.workers, worker_spec=spec))
            finally:
                planner.close()
    for m, p in missing.items():
        print(f"{m}: no artifacts at {p}; train them with: mstt-train --method {m} --data DATA --out {p} "
              f"(see mstt-train --method {m} --help; a method trained per target has one folder per target, "
              f"{p}/<target>; benchmarks/train_baselines.sh trains every baseline)")
    if not by_method:
        return 1
    print(format_comparison(args.env, by_method))
    print(f"({args.episodes} episodes per target and method, seed {args.seed}, in-process, "
          f"{time.perf_counter() - t0:.1f} s)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({args.env: by_method, "meta": {
            "episodes": args.episodes, "seed": args.seed, "missing": sorted(missing), "planners": infos}}, indent=2))
    return 0 if not missing else 3


def _eval_cmd(args) -> int:
    if args.map:
        from sim_client.worlds import configure_world

        configure_world(args.env, args.map)
    if args.methods:
        return _compare_cmd(args)
    world = get_world(args.env)
    targets = args.targets.split(",") if args.targets else list(world.targets)
    for t in targets:
        if t not in world.env_ids or (t not in world.targets and not args.in_process):
            world.check_target(t)    # the source world is allowed in-process (a sanity row for mask-free planners)
    from sim_client.remote import default_run_id

    run = args.run or default_run_id()
    over = plan_overrides(args.overrides)
    if over and not args.in_process:
        raise ValueError("--set changes the planner loaded here: use it with --in-process "
                         "(a planner server takes its settings from its own artifacts)")
    if args.in_process:
        planner = InProcess(args.artifacts, args.env, args.n_candidates, plan_overrides=over or None)
    else:
        planner = OverZenoh(args.env, args.connect, args.wait, args.n_candidates, run, args.prefix)
    try:
        info = planner.info()
        execution = args.execution or info.get("execution", "open_loop")
        replan_every = args.replan_every or info.get("replan_every")
        t0 = time.perf_counter()
        from sim_client.parallel import worker_spec

        spec = worker_spec(in_process=args.in_process, env=args.env, n_candidates=args.n_candidates,
                           artifacts=args.artifacts, plan_overrides=over if args.in_process else None,
                           connect=args.connect, prefix=args.prefix, wait=args.wait,
                           manifest_hash=None if args.in_process else planner.remote.manifest_hash)
        results = evaluate(args.env, targets, args.episodes, planner, seed=args.seed, demo_file=args.demo,
                           execution=execution, png_dir=Path(args.png_dir) if args.png_dir else None,
                           progress=not args.quiet, publish=not args.in_process,
                           replan_every=replan_every, workers=args.workers, worker_spec=spec,
                           tracking=info.get("tracking"))
        wall = time.perf_counter() - t0
    finally:
        planner.close()
    print(format_table(args.env, results, method=info.get("method", "mstt")))
    print(f"({args.episodes} episodes per target, seed {args.seed}, execution {execution}, "
          f"replan every {replan_every or 'H'} steps, "
          f"{'in-process' if args.in_process else 'over Zenoh ' + args.connect}, {wall:.1f} s; "
          f"{'PNGs in ' + args.png_dir if args.png_dir else 'no PNGs'})")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({args.env: results, "meta": {
            "episodes": args.episodes, "seed": args.seed, "execution": execution, "replan_every": replan_every,
            "transport": "in-process" if args.in_process else "zenoh", "planner": info}}, indent=2))
    return 0
