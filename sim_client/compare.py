"""``sim-client eval --methods all`` (or ``--method NAME``): every method measured here, side by
side in the paper's layout (Table 1: Return, Steps, Goal per target and the average; Table 2 adds
Cost and Failure), each cell ``ours [paper]``.

Artifacts are looked up under ``--baselines ROOT``: ``ROOT/<env>/<method>/`` for the methods trained
on the source data only (bc, diffuser), ``ROOT/<env>/<method>/<target>/`` for those that use target
information (bc_ta, dara: action-labelled expert data; diffuser_t: the target's observation-only
demo). MSTT comes from ``--artifacts`` or the embedded folder. Missing folders are reported with the
command that trains them (``benchmarks/train_baselines.sh`` trains them all).
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from shared.specs import get_spec
from sim_client.paper_baselines import METHOD_ORDER, METHOD_TITLES, PAPER, PER_TARGET

# the columns of each world's table: (title, summary key, kind)
COLUMNS = {"maze2d": (("Return", "return", "ms"), ("Steps", "steps", "ms"), ("Goal", "goal_rate", "pct")),
           "fetch": (("Return", "return", "ms"), ("Cost", "cost", "ms"), ("Goal", "goal_rate", "pct"),
                     ("Failure", "failure_rate", "pct"))}


def artifact_dir(root: Path, env: str, method: str, target: str) -> Path:
    base = Path(root) / env / method
    return base / target if method in PER_TARGET else base


def train_command(env: str, method: str, target: str, root: Path, data: str = "data/ENV") -> str:
    out = artifact_dir(root, env, method, target)
    data = data.replace("ENV", env)
    src = f"mstt-train --method {method} --env {env} --data {data} --out {out}"
    if method in ("bc_ta", "dara"):
        return (f"sim-client collect --env {env} --expert --variant {target} --episodes 20 --out {data}_expert_{target}"
                f" && {src} --target-data {data}_expert_{target}"
                + (f" --init {artifact_dir(root, env, 'bc', target)}" if method == "bc_ta" else ""))
    if method == "diffuser_t":
        return (f"sim-client demo --env {env} --target {target} --out {data}_demo_{target}.csv && {src} "
                f"--demo {data}_demo_{target}.csv --target {target} --init {artifact_dir(root, env, 'diffuser', target)}")
    return src


def _cell(res: Optional[dict], key: str, kind: str) -> str:
    if res is None:
        return "-"
    if kind == "pct":
        return f"{res[key] * 100:.0f}%"
    return f"{res[key + '_mean']:.2f}±{res[key + '_std']:.2f}"


def _avg(results: Dict[str, dict], targets: List[str], key: str, kind: str) -> str:
    rows = [results.get(t) for t in targets]
    if not rows or any(r is None for r in rows):
        return "-"
    if kind == "pct":
        return f"{np.mean([r[key] for r in rows]) * 100:.1f}%"
    return f"{np.mean([r[key + '_mean'] for r in rows]):.2f}"


def format_tables(env: str, results: Dict[str, Dict[str, dict]], targets: List[str]) -> str:
    """``results``: method -> target -> summary. Rows: target x metric (+ Avg over the spec's targets)."""
    cols = COLUMNS.get(env, COLUMNS["maze2d"])
    methods = [m for m in METHOD_ORDER if m in results] + [m for m in results if m not in METHOD_ORDER]
    width = 30
    head = f"{'Env':<7}{'Metric':<9}" + "".join(f"{METHOD_TITLES.get(m, m) + ' [paper]':<{width}}" for m in methods)
    lines = [head, "-" * len(head)]
    spec_targets = [t for t in targets if t in get_spec(env).targets]
    rows = list(targets) + (["Avg"] if len(spec_targets) > 1 else [])
    for t in rows:
        for i, (title, key, kind) in enumerate(cols):
            cells = []
            for m in methods:
                ours = _avg(results[m], spec_targets, key, kind) if t == "Avg" else _cell(results[m].get(t), key, kind)
                paper = PAPER.get(env, {}).get(m, {}).get(t, {}).get(title, "-")
                cells.append(f"{ours + ' [' + paper + ']':<{width}}")
            lines.append(f"{t if i == 0 else '':<7}{title:<9}" + "".join(cells))
    return "\n".join(lines)


def run(args) -> int:
    """The ``sim-client eval --method/--methods`` job (in-process)."""
    import torch

    from planner_server.methods import artifact_method, load_artifacts
    from sim_client.evaluate import InProcess, evaluate

    torch.set_num_threads(1)
    env = args.env
    spec = get_spec(env)
    targets = args.targets.split(",") if args.targets else list(spec.targets)
    if args.methods:
        methods = list(METHOD_ORDER) if args.methods == "all" else args.methods.split(",")
    else:
        methods = [args.method]
    unknown = [m for m in methods if m not in METHOD_TITLES]
    if unknown:
        raise ValueError(f"unknown method(s) {', '.join(unknown)}; choose from {', '.join(METHOD_ORDER)} or all")
    root = Path(args.baselines)
    results: Dict[str, Dict[str, dict]] = {m: {} for m in methods}
    missing, folders, wall = [], {}, {}
    for m in methods:
        t0 = time.perf_counter()
        for t in targets:
            if m == "mstt":
                src = args.artifacts
            else:
                if t not in spec.targets and m in PER_TARGET:
                    continue            # no target information exists for the source world
                d = artifact_dir(root, env, m, t)
                if not (d / "manifest.json").is_file():
                    missing.append(train_command(env, m, t, root, args.data))
                    continue
                if artifact_method(d) != m:
                    raise ValueError(f"{d} holds {artifact_method(d)!r} artifacts, not {m!r}")
                src = str(d)
            planner = InProcess(src, env)
            info = planner.info()
            folders.setdefault(m, {})[t] = str(src or "embedded")
            res = evaluate(env, [t], args.episodes, planner, seed=args.seed, demo_file=args.demo,
                           execution=args.execution or info.get("execution", "open_loop"),
                           png_dir=Path(args.png_dir) / m if args.png_dir else None, progress=not args.quiet,
                           replan_every=args.replan_every or info.get("replan_every"), tracking=info.get("tracking"))
            results[m][t] = res[t]
        wall[m] = round(time.perf_counter() - t0, 1)
    print(format_tables(env, results, targets))
    print(f"({args.episodes} episodes per cell, seed {args.seed}, in-process; cells: ours [paper]; "
          f"BC_ta and DARA use action-labelled expert target data, Diffuser_t the target's observation-only demo, "
          f"MSTT the observation-only demo only)")
    print("seconds per method: " + ", ".join(f"{m} {s}" for m, s in wall.items()))
    if missing:
        print("missing artifacts; train them with (or run benchmarks/train_baselines.sh):")
        for c in missing:
            print("  " + c)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({env: results, "meta": {
            "episodes": args.episodes, "seed": args.seed, "targets": targets, "artifacts": folders,
            "seconds": wall, "missing": missing, "paper": PAPER.get(env, {})}}, indent=2))
    return 0
