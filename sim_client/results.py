"""Evaluation results on disk: one file per run, written atomically, and one table merged from many.

A run's results document (``sim-client eval --json``) is ``{env: {target: summary}, "meta": {...}}``
with ``meta`` naming the run id, the seeds (``seed`` .. ``seed + episodes - 1``), the demo and the
planner. Several sim clients writing into one folder name their files by run id (``--json
DIR/{run}.json``) and may also merge into one table (``--merge-into FILE``): under an exclusive
lock on ``FILE.lock`` the merged file is read, this run added, the table recomputed, and the file
replaced in one rename, so concurrent clients never lose each other's runs and a reader never
sees half a file. ``sim-client merge`` recomputes a merged table from run files afterwards (for
files gathered from several hosts).

Merging, per env and target, over runs of the same planner (manifest hash, execution, replan
interval, candidates) and the same demo:

- runs over the same seeds are the same episodes (the planner is deterministic per seed): they
  count once, and must agree on every figure but timings (else an error names them);
- runs over disjoint seeds are pooled (a built-in demo depends on the run's first seed, so such
  runs may each have had their own demo: ``demo_digest``, ``demo_points`` and ``feasible_tokens``
  then list each part's): ``episodes`` and ``decisions`` add up, mean/std pairs are
  pooled exactly (the std is the population std of all episodes, as ``summarize`` computes it),
  per-episode rates are episode-weighted, ``fallback_rate`` decision-weighted, ``*_min`` / ``*_max``
  are the min / max; a figure that cannot be pooled exactly from summaries (a median, a rate over
  unrecorded counts) is combined as stated in ``meta["approximate"]``;
- runs whose seeds overlap only in part cannot be merged from summaries: an error says so.
"""
from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Dict, Iterable, List, Mapping, Optional

TIMING_KEYS = ("plan_ms_p50",)
#: summary fields that are rates over decisions, not over episodes: their weight
DECISION_RATES = {"fallback_rate": "decisions"}
#: fields pooled approximately (their exact weights are not in a summary): how
APPROXIMATE = {"fallback_rate_before_goal": "decision-weighted", "rejection_rate": "decision-weighted",
               "plan_ms_p50": "episode-weighted mean of the runs' medians"}
SAME_ACROSS_RUNS = ("feasible_tokens", "demo_points", "demo_digest")


class MergeError(ValueError):
    """Runs that cannot be merged into one table (different planners, partly overlapping seeds, disagreement)."""


def fill_run(path: Optional[str], run: str) -> Optional[str]:
    """``{run}`` in an output path -> the run id (``--json out/{run}.json``)."""
    return None if path is None else str(path).replace("{run}", run)


def write_json_atomic(path, obj) -> Path:
    """Write JSON to a temporary file beside ``path`` and rename it over ``path`` (atomic on POSIX)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=2)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


@contextmanager
def locked(path):
    """An exclusive advisory lock on ``path``.lock (fcntl; the same host or a filesystem that honours it)."""
    import fcntl

    lock = Path(str(path) + ".lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "a+") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


# ---------------------------------------------------------------------------- one run


def run_of(doc: Mapping) -> str:
    meta = doc.get("meta") or {}
    if not meta.get("run"):
        raise MergeError("a results file without a run id (meta.run): written before runs were named; "
                         "re-run it, or give it one by hand")
    return str(meta["run"])


def envs_of(doc: Mapping) -> List[str]:
    return [k for k in doc if k not in ("meta", "runs")]


def _planner_key(meta: Mapping) -> tuple:
    p = meta.get("planner") or {}
    return (p.get("manifest_hash"), p.get("method"), meta.get("execution"), meta.get("replan_every"),
            meta.get("n_candidates"), meta.get("demo"))


# ---------------------------------------------------------------------------- merging


def _pool(parts: List[Mapping]) -> dict:
    """Pool per-target summaries over disjoint episode sets (see the module docstring)."""
    if len(parts) == 1:
        return dict(parts[0])
    n = [float(p["episodes"]) for p in parts]
    N = sum(n)
    out: dict = {"episodes": int(N)}
    keys = [k for k in parts[0] if all(k in p for p in parts)]
    for k in keys:
        vals = [p[k] for p in parts]
        if k in ("episodes",):
            continue
        if k == "decisions":
            out[k] = int(sum(vals))
        elif k in SAME_ACROSS_RUNS:           # the demo's: one value, or each part's where they differ
            out[k] = vals[0] if len(set(map(str, vals))) == 1 else vals
        elif k.endswith("_std") and k[:-4] + "_mean" in parts[0]:
            continue                                    # with its mean
        elif k.endswith("_mean") and k[:-5] + "_std" in parts[0]:
            stds = [p[k[:-5] + "_std"] for p in parts]
            m = sum(w * v for w, v in zip(n, vals)) / N
            second = sum(w * (s * s + v * v) for w, s, v in zip(n, stds, vals)) / N
            out[k] = float(m)
            out[k[:-5] + "_std"] = float(max(0.0, second - m * m) ** 0.5)
        elif k.endswith("_min"):
            out[k] = float(min(vals))
        elif k.endswith("_max"):
            out[k] = float(max(vals))
        elif any(v is None for v in vals):
            out[k] = None
        elif isinstance(vals[0], (int, float)) and not isinstance(vals[0], bool):
            w = [float(p[DECISION_RATES[k]]) for p in parts] if k in DECISION_RATES else \
                [float(p.get("decisions", 1)) for p in parts] if APPROXIMATE.get(k) == "decision-weighted" else n
            out[k] = float(sum(a * b for a, b in zip(w, vals)) / max(sum(w), 1e-12))
    return out


def _same(a: Mapping, b: Mapping) -> bool:
    ka = {k: v for k, v in a.items() if k not in TIMING_KEYS}
    kb = {k: v for k, v in b.items() if k not in TIMING_KEYS}
    return ka == kb


def merge(docs: Iterable[Mapping]) -> dict:
    """One results document from many runs' (see the module docstring); ``meta`` says what went in."""
    docs = list(docs)
    if not docs:
        raise MergeError("nothing to merge")
    by_run: Dict[str, Mapping] = {}
    for d in docs:
        for r, sub in (d.get("runs") or {run_of(d): d}).items():     # a merged file brings its runs
            by_run[r] = sub
    runs = sorted(by_run)
    keys = {_planner_key(by_run[r].get("meta") or {}) for r in runs}
    if len(keys) > 1:
        raise MergeError(f"runs of different planners or settings cannot share a table: {sorted(map(str, keys))}")
    out: dict = {}
    seeds_meta: dict = {}
    duplicates: List[List[str]] = []
    for r in runs:
        for env in envs_of(by_run[r]):
            out.setdefault(env, {})
    for env in out:
        targets = []
        for r in runs:
            targets += [t for t in by_run[r].get(env, {}) if t not in targets]
        for t in targets:
            groups: Dict[tuple, List[str]] = {}       # seed range -> runs over exactly those seeds
            for r in runs:
                if t in by_run[r].get(env, {}):
                    m = by_run[r]["meta"]
                    rng = (int(m["seed"]), int(m["seed"]) + int(by_run[r][env][t]["episodes"]))
                    groups.setdefault(rng, []).append(r)
            ranges = sorted(groups)
            for (a0, a1), (b0, b1) in zip(ranges, ranges[1:]):
                if b0 < a1:
                    raise MergeError(f"{env} {t}: runs {groups[(a0, a1)]} (seeds {a0}..{a1 - 1}) and "
                                     f"{groups[(b0, b1)]} (seeds {b0}..{b1 - 1}) overlap in part; "
                                     "merge needs the same or disjoint seeds")
            parts = []
            for rng in ranges:
                rs = groups[rng]
                first = by_run[rs[0]][env][t]
                for other in rs[1:]:
                    if not _same(first, by_run[other][env][t]):
                        raise MergeError(f"{env} {t}: runs {rs[0]} and {other} ran the same seeds "
                                         f"{rng[0]}..{rng[1] - 1} with different results")
                if len(rs) > 1:
                    duplicates.append(rs)
                parts.append(first)
            out[env][t] = _pool(parts)
            seeds_meta.setdefault(env, {})[t] = [[a, b] for a, b in ranges]
    meta0 = dict(by_run[runs[0]].get("meta") or {})
    meta = {k: meta0.get(k) for k in ("execution", "replan_every", "n_candidates", "demo", "transport", "planner")}
    meta.update(runs=runs, seeds=seeds_meta, duplicates=duplicates,
                approximate={k: v for k, v in APPROXIMATE.items()
                             if len(runs) > 1 and any(k in r for e in out.values() for r in e.values())})
    out["meta"] = meta
    out["runs"] = {r: by_run[r] for r in runs}
    return out


def merge_into(path, doc: Mapping) -> dict:
    """Add one run's document to the merged file ``path`` (locked read-modify-replace; see above)."""
    path = Path(path)
    with locked(path):
        docs = [json.loads(path.read_text())] if path.is_file() else []
        merged = merge(docs + [doc])
        write_json_atomic(path, merged)
    return merged


def load_docs(paths: Iterable) -> List[dict]:
    """Results documents from files and folders (every ``*.json`` in a folder, not the lock files)."""
    docs = []
    for p in map(Path, paths):
        files = sorted(p.glob("*.json")) if p.is_dir() else [p]
        for f in files:
            d = json.loads(f.read_text())
            if isinstance(d, dict) and isinstance(d.get("meta"), dict) and ("run" in d["meta"] or "runs" in d):
                docs.append(d)
    return docs


# ---------------------------------------------------------------------------- the CLI


def _merge_cmd(args) -> int:
    from sim_client.tables import format_table

    docs = load_docs(args.inputs)
    if args.out and Path(args.out).is_file() and not args.replace:
        docs.append(json.loads(Path(args.out).read_text()))
    merged = merge(docs)
    if args.out:
        write_json_atomic(args.out, merged)
    method = (merged["meta"].get("planner") or {}).get("method", "mstt")
    for env in envs_of(merged):
        print(format_table(env, merged[env], method=method))
    print(f"({len(merged['meta']['runs'])} run(s): {', '.join(merged['meta']['runs'])}"
          + (f"; wrote {args.out}" if args.out else "") + ")")
    return 0


def add_parser(sub) -> None:
    from shared.cliargs import HelpFormatter

    m = sub.add_parser("merge", help="merge several runs' results files into one table", formatter_class=HelpFormatter)
    m.add_argument("inputs", nargs="+", help="results files (sim-client eval --json) or folders of them")
    m.add_argument("--out", help="write the merged document here (atomically; runs already in it are kept)")
    m.add_argument("--replace", action="store_true", help="with --out: start from the inputs only")
    m.set_defaults(func=_merge_cmd)
