"""``mstt-sweep``: a paper table over several training seeds, as Ray tasks, resumable.

    mstt-sweep tables --env maze2d --seeds 0,1,2 --ray auto           # Table 1 on a cluster
    mstt-sweep tables --env fetch --seeds 0,1,2                       # Table 2 on a Ray instance started here
    mstt-sweep tables --env maze2d --seeds 0,1 --targets T1 --tiny --steps 3000 --episodes 2   # seconds

One command does what ``benchmarks/table1.sh`` did on one host, for every training seed:

1. **data** (once, ``--data-seed``): the source dataset (``sim-client collect``) and, per target,
   what the table's methods need: the scripted expert's action-labelled episodes (``sim-client
   collect --expert``) and the built-in observation-only demo (``sim-client demo``);
2. **training**: every method of the world's paper table (``--methods``), per training seed and,
   for a method trained per target, per target, with ``mstt-train --method NAME --seed S`` — what
   each method is trained from is its registry entry's ``TrainRecipe`` (``planner_server/methods/
   base.py``), so this file names no method; a job whose recipe says ``init`` waits for that
   method's folder of the same seed;
3. **evaluation**: every (seed, method, target) with ``sim-client eval --in-process --artifacts
   DIR --targets T``, the same episode seeds (``--eval-seed`` ..) for every training seed;
4. **the table**: per method and target, the mean over training seeds of each column's per-seed
   figure, ± the half-width of its 95 % confidence interval (Student's t, n - 1 degrees of
   freedom), beside the paper's figure; ``WORK/table.{txt,json}`` hold it with every seed's row.

Every job is a Ray task that asks for its resources (``--train-cpus``/``--train-gpus``: a GPU
request places a training job on a GPU node and trains there with ``--device cuda``, for the
methods that train on CUDA; the others ask for CPUs only). A job runs the project's own CLI in a
fresh process on whichever node Ray picks, in a scratch folder: its inputs travel to it through
Ray's object store as bundles (a folder's files, msgpack-encoded: the datasets' HDF5 and JSON,
the artifacts' safetensors and JSON, never pickled objects) and its output folder comes back the
same way, so the nodes share no filesystem. The driver writes each output into ``WORK`` by one
rename once its job finished, with the job's log beside it (``WORK/logs``) and its time and CPU
time in ``WORK/jobs.json``. What is already in ``WORK`` is kept and not run again, so an
interrupted sweep (Ctrl-C, SIGTERM, a lost driver) resumes where it stopped; a worker that dies mid-job is
retried by Ray (``--retries``); a job that fails is reported with its log, and what depends on it
is skipped.

Layout: ``WORK/data/<env>`` (source data), ``WORK/data/<env>_expert_<T>``, ``WORK/data/<env>_demo_<T>``;
``WORK/seed<S>/artifacts/<env>/<method>[/<T>]`` (the layout ``sim-client eval --methods
--artifacts-root WORK/seed<S>/artifacts`` reads); ``WORK/seed<S>/eval/<method>/<T>.json``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

from shared import codec

BUNDLE_LIMITS = codec.Limits(max_bytes=4 << 30, max_elements=1 << 31, max_container_len=1 << 20)
MODULES = {"sim-client": "sim_client.cli", "mstt-train": "planner_server.train_cli"}
LOG_TAIL = 20_000
#: two-sided 95 % quantiles of Student's t by degrees of freedom (beyond 30: 1.96, the normal's)
T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262,
        10: 2.228, 11: 2.201, 12: 2.179, 13: 2.160, 14: 2.145, 15: 2.131, 16: 2.120, 17: 2.110,
        18: 2.101, 19: 2.093, 20: 2.086, 21: 2.080, 22: 2.074, 23: 2.069, 24: 2.064, 25: 2.060,
        26: 2.056, 27: 2.052, 28: 2.048, 29: 2.045, 30: 2.042}


# ---------------------------------------------------------------------------- bundles


def pack(path) -> bytes:
    """A file or a folder's files as one msgpack bundle ``{"kind", "files": {relpath: bytes}}``."""
    path = Path(path)
    if path.is_file():
        return codec.encode({"kind": "file", "files": {path.name: path.read_bytes()}})
    files = {str(f.relative_to(path)): f.read_bytes() for f in sorted(path.rglob("*")) if f.is_file()}
    return codec.encode({"kind": "dir", "files": files})


def unpack(bundle: bytes, folder) -> Path:
    """Write a bundle under ``folder``: a folder bundle's files in it (returns ``folder``), a
    one-file bundle as ``folder/<its name>`` (returns that file)."""
    b = codec.decode(bundle, limits=BUNDLE_LIMITS)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    root = str(folder.resolve()) + os.sep
    for rel, data in b["files"].items():
        f = (folder / rel).resolve()
        if not str(f).startswith(root):
            raise ValueError(f"bundle entry {rel!r} points outside its folder")
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(data)
    return folder / next(iter(b["files"])) if b["kind"] == "file" else folder


def install(bundle: bytes, final: Path) -> None:
    """Put a bundle at ``final`` by one rename (a reader sees all of it or nothing)."""
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=final.parent))
    try:
        got = unpack(bundle, tmp / "out")
        if final.is_dir() and got.is_dir():
            shutil.rmtree(final)
        os.replace(got, final)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# ---------------------------------------------------------------------------- one job (a task)


def _die_with_parent() -> None:
    """In a job's process, before exec: be killed when the worker that started it dies (Linux
    ``PR_SET_PDEATHSIG``), so a cancelled or killed task leaves no training running behind it."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def run_job(spec_bytes: bytes, *bundles: bytes) -> bytes:
    """Run one CLI job in a scratch folder (the body of a Ray task). ``spec``: ``{"argv": [CLI,
    ...], "inputs": [name, ...] (one bundle each, in order), "output": "out" (a folder) or
    "out.SUFFIX" (a file)}``; ``{in:NAME}`` and ``{out}`` in ``argv`` become the scratch paths. Returns msgpack ``{"rc",
    "log", "output" (a bundle or None), "seconds", "cpu_seconds", "node"}``."""
    import resource
    import socket

    spec = codec.decode(spec_bytes, limits=BUNDLE_LIMITS)
    with tempfile.TemporaryDirectory(prefix="mstt-job-") as tmp:
        tmp = Path(tmp)
        paths = {name: unpack(bundle, tmp / "in" / name) for name, bundle in zip(spec["inputs"], bundles)}
        out = tmp / spec["output"]
        argv = []
        for a in spec["argv"]:
            for name, pth in paths.items():
                a = a.replace("{in:" + name + "}", str(pth))
            argv.append(a.replace("{out}", str(out)))
        cmd = [sys.executable, "-m", MODULES[argv[0]], *argv[1:]]
        env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"), PYTHONUNBUFFERED="1")
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=tmp, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)
        secs = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        log = p.stdout.decode(errors="replace")
        output, rc = None, int(p.returncode)
        if rc == 0:
            if out.exists():
                output = pack(out)
            else:
                log += f"\n[mstt-sweep] the job exited 0 but wrote nothing at {spec['output']}"
                rc = 1
        return codec.encode({
            "rc": rc,
            "log": log[-LOG_TAIL:], "output": output, "seconds": round(secs, 2),
            "cpu_seconds": round((after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), 2),
            "node": socket.gethostname()})


# ---------------------------------------------------------------------------- the plan


@dataclass
class Job:
    name: str                       # unique, also the log's name
    kind: str                       # data | train | eval
    argv: List[str]
    output: str                     # "out" (a folder) or "out.SUFFIX" (a file), in the job's scratch folder
    dest: Path                      # where its output goes in WORK
    inputs: Dict[str, str] = field(default_factory=dict)   # placeholder name -> job name
    cpus: float = 1.0
    gpus: float = 0.0
    seed: Optional[int] = None
    method: Optional[str] = None
    target: Optional[str] = None


def _targets(world, args) -> List[str]:
    targets = args.targets.split(",") if args.targets else list(world.targets)
    for t in targets:
        world.check_target(t)
    return targets


def table_methods(world, args) -> tuple:
    """(methods to train, methods shown as rows): the methods of the world's paper table
    (``--methods all``) or the ones named, and before each the method it is trained from
    (its recipe's ``init``: trained, not a row unless asked for); each must have a recipe."""
    from planner_server.methods import get_method, method_names

    if args.methods in (None, "all"):
        methods = [m for m in method_names() if m in world.paper]
    else:
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in method_names()]
    if unknown:
        raise ValueError(f"unknown method(s) {', '.join(unknown)}; known: {', '.join(method_names())}")
    if not methods:
        raise ValueError(f"{world.name} has no paper table (World.paper): name the methods with --methods")
    rows, train = list(methods), []

    def need(m):
        recipe = get_method(m).recipe
        if recipe is None:
            raise ValueError(f"no training recipe for {m} (Method.recipe in its registry entry): a sweep cannot train it")
        if recipe.init and recipe.init not in train:
            need(recipe.init)
        if m not in train:
            train.append(m)

    for m in rows:
        need(m)
    return train, rows


def plan_jobs(args) -> List[Job]:
    """Every job of the sweep, in an order where a job comes after the jobs it needs."""
    from planner_server.methods import get_method
    from sim_client.worlds import get_world

    world = get_world(args.env)
    targets = _targets(world, args)
    methods, rows = table_methods(world, args)
    work, env = Path(args.work), args.env
    data = work / "data"
    jobs = [Job("data", "data", ["sim-client", "collect", "--env", env, "--steps", str(args.steps), "--seed",
                                 str(args.data_seed), "--out", "{out}", "--quiet"], "out", data / env)]
    recipes = {m: get_method(m).recipe for m in methods}
    for t in targets:
        if any(r.per_target and r.target_data for r in recipes.values()):
            jobs.append(Job(f"expert-{t}", "data", [
                "sim-client", "collect", "--env", env, "--expert", "--variant", t, "--episodes",
                str(args.expert_episodes), "--seed", str(args.data_seed), "--out", "{out}", "--quiet"],
                "out", data / f"{env}_expert_{t}", target=t))
        if any(r.per_target and r.demo for r in recipes.values()):
            jobs.append(Job(f"demo-{t}", "data", ["sim-client", "demo", "--env", env, "--target", t, "--seed",
                                                  str(args.data_seed), "--out", "{out}"],
                            "out.npy", data / f"{env}_demo_{t}.npy", target=t))
    for s in args.seeds:
        root = work / f"seed{s}" / "artifacts" / env
        for m in methods:
            r = recipes[m]
            method = get_method(m)
            gpu = args.train_gpus if "cuda" in method.train_devices else 0.0
            for t in (targets if r.per_target else [None]):
                argv = ["mstt-train", "--method", m, "--env", env, "--data", "{in:data}", "--out", "{out}",
                        "--seed", str(s), "--threads", "1", "--quiet"]
                inputs = {"data": "data"}
                if args.tiny:
                    argv.append("--tiny")
                if gpu > 0:
                    argv += ["--device", "cuda"]
                if t is not None:
                    argv += ["--target", t]
                if r.target_data:
                    argv += ["--target-data", "{in:expert}"]
                    inputs["expert"] = f"expert-{t}"
                if r.demo:
                    argv += ["--demo", "{in:demo}"]
                    inputs["demo"] = f"demo-{t}"
                if r.init:
                    up = f"train-s{s}-{r.init}" + (f"-{t}" if recipes[r.init].per_target else "")
                    argv += ["--init", "{in:init}"]
                    inputs["init"] = up
                jobs.append(Job(f"train-s{s}-{m}" + (f"-{t}" if t else ""), "train", argv, "out",
                                root / m / t if t else root / m, inputs, cpus=args.train_cpus, gpus=gpu,
                                seed=s, method=m, target=t))
        for m in rows:
            for t in targets:
                art = f"train-s{s}-{m}" + (f"-{t}" if recipes[m].per_target else "")
                jobs.append(Job(f"eval-s{s}-{m}-{t}", "eval", [
                    "sim-client", "eval", "--env", env, "--in-process", "--artifacts", "{in:art}", "--targets", t,
                    "--episodes", str(args.episodes), "--seed", str(args.eval_seed), "--png-dir", "", "--quiet",
                    "--run", f"sweep-s{s}-{m}-{t}", "--json", "{out}"], "out.json",
                    work / f"seed{s}" / "eval" / m / f"{t}.json", {"art": art}, cpus=args.eval_cpus,
                    seed=s, method=m, target=t))
    return jobs


# ---------------------------------------------------------------------------- the driver


def _done(job: Job) -> bool:
    """Its output is in WORK (put there by one rename, so there is all of it)."""
    if job.output != "out":
        return job.dest.is_file()
    return job.dest.is_dir() and any(job.dest.iterdir())


def run_sweep(args, jobs: List[Job], progress: bool = True) -> dict:
    """Run the jobs not done yet as Ray tasks (each once its inputs exist). Returns a summary."""
    from tqdm import tqdm

    from sim_client.cluster import connect, import_ray

    work = Path(args.work)
    (work / "logs").mkdir(parents=True, exist_ok=True)
    by_name = {j.name: j for j in jobs}
    kept = [j.name for j in jobs if _done(j)]
    todo = [j for j in jobs if not _done(j)]
    summary = {"kept": kept, "ran": [], "failed": [], "skipped": []}
    if not todo:
        return summary
    owned = connect(args.ray, local_cpus=args.local_cpus)
    import signal

    signal.signal(signal.SIGTERM, _stop)    # after Ray's own handler (which would just exit)
    ray = import_ray()
    remote = ray.remote(run_job)
    times_path = work / "jobs.json"
    times = json.loads(times_path.read_text()) if times_path.is_file() else {}
    refs: Dict[str, object] = {}            # job name -> ObjectRef of its output bundle (inputs of others)
    running: Dict[object, Job] = {}
    waiting = list(todo)
    failed: set = set()
    # a priority scheduler over Ray's FIFO one: at most as many jobs out as the cluster has CPUs, the
    # ready job with the most jobs depending on it first (the critical path: a base method before
    # its fine-tuned ones), data before training before evaluation
    dependents: Dict[str, int] = {j.name: 0 for j in jobs}
    for j in reversed(jobs):
        for u in j.inputs.values():
            dependents[u] += 1 + dependents[j.name]
    rank = {"data": 0, "train": 1, "eval": 2}
    waiting.sort(key=lambda j: (rank[j.kind], -dependents[j.name]))
    slots = max(1, int(float(ray.cluster_resources().get("CPU", 1)) // max(min(j.cpus for j in todo), 1e-9)))
    bar = tqdm(total=len(jobs), initial=len(kept), desc=f"sweep {args.env}", disable=not progress, mininterval=1.0)

    def bundle_ref(name: str):
        if name not in refs:
            refs[name] = ray.put(pack(by_name[name].dest))
        return refs[name]

    try:
        while waiting or running:
            for j in list(waiting):
                if len(running) >= slots:
                    break
                ups = list(j.inputs.values())
                if any(u in failed for u in ups):
                    waiting.remove(j)
                    failed.add(j.name)
                    summary["skipped"].append(j.name)
                    bar.update(1)
                    continue
                if all(_done(by_name[u]) for u in ups):
                    waiting.remove(j)
                    spec = codec.encode({"argv": j.argv, "inputs": list(j.inputs), "output": j.output})
                    ref = remote.options(num_cpus=j.cpus, num_gpus=j.gpus, max_retries=args.retries,
                                         retry_exceptions=False, name=j.name).remote(
                        spec, *[bundle_ref(u) for u in j.inputs.values()])
                    running[ref] = j
            if not running:
                break
            done, _ = ray.wait(list(running), num_returns=1)
            for ref in done:
                j = running.pop(ref)
                try:
                    res = codec.decode(ray.get(ref), limits=BUNDLE_LIMITS)
                except Exception as e:          # the task itself failed (its worker died too often)
                    res = {"rc": -1, "log": f"[mstt-sweep] the task failed: {type(e).__name__}: {e}", "output": None,
                           "seconds": None, "cpu_seconds": None, "node": None}
                (work / "logs" / f"{j.name}.log").write_text(res["log"])
                times[j.name] = {k: res[k] for k in ("rc", "seconds", "cpu_seconds", "node")}
                # its time is on disk before its output: a sweep stopped in between redoes the job
                # rather than keeping an output jobs.json does not know
                tmp = times_path.with_suffix(".tmp")
                tmp.write_text(json.dumps(times, indent=2))
                os.replace(tmp, times_path)
                if res["rc"] == 0:
                    install(res["output"], j.dest)
                    refs[j.name] = ray.put(res["output"])
                    summary["ran"].append(j.name)
                else:
                    failed.add(j.name)
                    summary["failed"].append(j.name)
                    tqdm.write(f"mstt-sweep: {j.name} failed (exit {res['rc']}); log: {work / 'logs' / (j.name + '.log')}",
                               file=sys.stderr)
                bar.update(1)
    except BaseException:
        # Our own local instance: its shutdown (below) ends every worker, and a job's processes die
        # with their worker (PR_SET_PDEATHSIG). Force-cancelling there raced with tasks finishing at
        # that moment, and Ray 2.60's driver then aborted on a failed internal check ("Tried to
        # complete task that was not pending") instead of exiting 130. A cluster we only joined keeps
        # its tasks unless cancelled: those not finished by now are.
        if not owned and running:
            ready, _ = ray.wait(list(running), num_returns=len(running), timeout=0)
            for ref in running:
                if ref not in ready:
                    ray.cancel(ref, force=True)
        raise
    finally:
        bar.close()
        if owned:
            ray.shutdown()
    return summary


# ---------------------------------------------------------------------------- the table


def t975(n: int) -> float:
    """The two-sided 95 % quantile of Student's t with ``n - 1`` degrees of freedom."""
    return T975.get(n - 1, 1.96) if n > 1 else float("nan")


def mean_ci(values: List[float]) -> tuple:
    """(mean, half-width of the 95 % confidence interval of the mean; nan for one value)."""
    n = len(values)
    m = sum(values) / n
    if n < 2:
        return m, float("nan")
    sd = math.sqrt(sum((v - m) ** 2 for v in values) / (n - 1))
    return m, t975(n) * sd / math.sqrt(n)


def collect_table(args, jobs: List[Job]) -> dict:
    """Per method, target and column: every seed's figure, and their mean ± 95 % CI."""
    from sim_client.worlds import get_world

    world = get_world(args.env)
    rows: dict = {}
    for j in jobs:
        if j.kind == "eval" and j.dest.is_file():
            r = json.loads(j.dest.read_text())[args.env][j.target]
            rows.setdefault(j.method, {}).setdefault(j.target, {})[j.seed] = r
    out: dict = {}
    for m, by_t in rows.items():
        for t, by_seed in by_t.items():
            cell = {"seeds": sorted(by_seed)}
            for c in world.columns:
                vals = [by_seed[s][c.key if c.kind == "percent" else c.key + "_mean"] for s in sorted(by_seed)]
                mean, ci = mean_ci(vals)
                cell[c.title] = {"mean": mean, "ci95": ci, "per_seed": vals}
            out.setdefault(m, {})[t] = cell
        full = [t for t in by_t if set(by_t[t]) == set(args.seeds)]
        if len(full) > 1:          # the paper's Average: per seed, the mean over targets
            cell = {"seeds": list(args.seeds)}
            for c in world.columns:
                key = c.key if c.kind == "percent" else c.key + "_mean"
                vals = [sum(by_t[t][s][key] for t in full) / len(full) for s in args.seeds]
                mean, ci = mean_ci(vals)
                cell[c.title] = {"mean": mean, "ci95": ci, "per_seed": vals}
            out[m]["Average"] = cell
    return out


def format_sweep_table(env: str, table: dict, seeds: List[int]) -> str:
    """One block per target (and the average), a row per method: mean ± 95 % CI (the paper's figure)."""
    from sim_client.worlds import get_world

    world = get_world(env)
    cols = world.columns
    targets: List[str] = []
    for by_t in table.values():
        targets += [t for t in by_t if t not in targets and t != "Average"]
    if any("Average" in by_t for by_t in table.values()):
        targets.append("Average")

    def fmt(col, cell) -> str:
        if cell is None:
            return "-"
        k = 100.0 if col.kind == "percent" else 1.0
        mean, ci = cell["mean"] * k, cell["ci95"] * k
        unit = "%" if col.kind == "percent" else ""
        return f"{mean:.1f}{unit}" + ("" if math.isnan(ci) else f" ± {ci:.1f}")

    lines = []
    for t in targets:
        hdr = f"{world.name} {t:<10}" + "".join(f"{c.title:>34}" for c in cols)
        lines += [hdr, "-" * len(hdr)]
        for m, by_t in table.items():
            if t not in by_t:
                continue
            paper = world.paper.get(m, {}).get(t, {})
            cells = [f"{fmt(c, by_t[t].get(c.title))} ({paper.get(c.title, '-')})" for c in cols]
            lines.append(f"{m:<{len(world.name) + 11}}" + "".join(f"{x:>34}" for x in cells))
        lines.append("")
    lines.append(f"each cell: the mean over training seeds {','.join(map(str, seeds))} of the per-seed figure "
                 f"± the half-width of its 95 % confidence interval (Student's t) (the paper's figure)")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- the CLI


def _seeds(text: str) -> List[int]:
    try:
        seeds = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds wants comma-separated integers, got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"--seeds wants distinct integers, got {text!r}")
    return seeds


def build_parser() -> argparse.ArgumentParser:
    from sim_client.worlds import world_names

    p = argparse.ArgumentParser(prog="mstt-sweep", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("tables", help="collect, train every method of a paper table per seed, evaluate, "
                                      "print mean ± 95 %% CI over seeds beside the paper (resumable)")
    t.add_argument("--env", choices=world_names(), required=True, help="the world of the table")
    t.add_argument("--seeds", type=_seeds, default=[0, 1, 2], help="training seeds, comma-separated (default 0,1,2)")
    t.add_argument("--work", help="work folder (default runs/sweep_<env>); what is in it already is kept")
    t.add_argument("--methods", default="all",
                   help="comma-separated methods, or 'all' (default): the methods of the world's paper table")
    t.add_argument("--targets", help="comma-separated targets (default: all of the world's)")
    t.add_argument("--episodes", type=int, default=100, help="evaluation episodes per target (default 100)")
    t.add_argument("--eval-seed", type=int, default=0, help="first evaluation episode seed, the same for every "
                                                           "training seed (default 0)")
    t.add_argument("--steps", type=int, default=200_000, help="source data steps (default 200000, sim-client "
                                                             "collect's; VisualNav's tables use 5000)")
    t.add_argument("--data-seed", type=int, default=0, help="seed of the source data, expert data and demos (default 0)")
    t.add_argument("--expert-episodes", type=int, default=20,
                   help="scripted-expert episodes per target for the methods that take target data (default 20)")
    t.add_argument("--tiny", action="store_true", help="train every method with mstt-train --tiny (tests: seconds)")
    t.add_argument("--ray", nargs="?", const="local", default="local", metavar="ADDRESS",
                   help="where the jobs run: 'local' (default) = a Ray instance started here, 'auto' = the "
                        "cluster this machine joined, HOST:PORT = that head node")
    t.add_argument("--local-cpus", type=int, default=None,
                   help="CPUs of a local Ray instance (default: all of this machine's)")
    t.add_argument("--train-cpus", type=float, default=1.0, help="CPUs each training job asks for (default 1)")
    t.add_argument("--train-gpus", type=float, default=0.0,
                   help="GPUs each training job of a CUDA-capable method asks for, trained with --device cuda "
                        "(default 0)")
    t.add_argument("--eval-cpus", type=float, default=1.0, help="CPUs each evaluation job asks for (default 1)")
    t.add_argument("--retries", type=int, default=2, help="retries of a job whose worker died (default 2)")
    t.add_argument("--dry-run", action="store_true", help="list the jobs (kept / to run) and stop")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=_tables_cmd)
    return p


def _tables_cmd(args) -> int:
    args.work = args.work or f"runs/sweep_{args.env}"
    jobs = plan_jobs(args)
    if args.dry_run:
        for j in jobs:
            print(f"{'have' if _done(j) else 'todo'}  {j.name:40s} -> {j.dest}")
        return 0
    t0 = time.perf_counter()
    summary = run_sweep(args, jobs, progress=not args.quiet)
    table = collect_table(args, jobs)
    work = Path(args.work)
    text = format_sweep_table(args.env, table, args.seeds) if table else "(no evaluation finished)"
    print(text)
    wall = time.perf_counter() - t0
    print(f"({len(summary['kept'])} jobs kept from {work}, {len(summary['ran'])} run, {len(summary['failed'])} failed, "
          f"{len(summary['skipped'])} skipped; {args.episodes} episodes per target and seed; {wall:.0f} s)")
    (work / "table.txt").write_text(text + "\n")
    tmp = work / "table.json.tmp"
    tmp.write_text(json.dumps({args.env: table, "meta": {
        "seeds": args.seeds, "episodes": args.episodes, "eval_seed": args.eval_seed, "steps": args.steps,
        "data_seed": args.data_seed, "expert_episodes": args.expert_episodes, "tiny": args.tiny,
        "jobs": summary}}, indent=2))
    os.replace(tmp, work / "table.json")
    return 0 if not summary["failed"] and not summary["skipped"] else 1


def _stop(signum, frame):
    raise KeyboardInterrupt                 # SIGTERM (a scheduler, a lost session) stops like Ctrl-C


def main(argv=None) -> int:
    import signal

    from sim_client.cluster import TaskError

    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _stop)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("mstt-sweep: interrupted; run the same command again to resume", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, KeyError, TaskError) as e:
        print(f"mstt-sweep {args.cmd}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
