#!/usr/bin/env python3
"""Episodes on a local Ray cluster against one process: the same table, and how much faster.

    python benchmarks/bench_ray.py --episodes 100                  # 3 Maze2D targets x 100 = 300 episodes
    python benchmarks/bench_ray.py --episodes 100 --pool           # also the local pool (--workers 2)
    python benchmarks/bench_ray.py --episodes 100 --keep-cluster   # leave the cluster up, print its address

Starts a Ray cluster of two nodes on this machine, as a cluster of two hosts would be started:
a head node (``ray start --head --block``, ``--head-cpus`` CPUs) and one worker node (``ray start
--address HEAD --block``, ``--worker-cpus`` CPUs), with token authentication (a fresh token for
the run, in ``RAY_AUTH_TOKEN``), no dashboard, no usage stats, their own ``--temp-dir``. Ray
advertises this machine's own address rather than 127.0.0.1 (it replaces loopback addresses
with the node's), so nothing leaves the machine but the cluster listens on that address for
the run. Then it runs the same command twice, in-process planners (the embedded artifacts):

    sim-client eval --env ENV --in-process --episodes N --workers 1 --json one.json
    sim-client eval --env ENV --in-process --episodes N --ray HEAD --json ray.json

and reports each one's wall clock (the whole process, and the evaluation as the CLI prints it),
the ratio, and whether the two tables are equal (every figure but the plan-time median). The
cluster's processes are stopped at the end (SIGTERM to the two ``ray start --block`` processes,
which stop what they started).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
TIMING_KEYS = {"plan_ms_p50"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ray_env(token: str) -> dict:
    return dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=token,
                RAY_worker_niceness="0", PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")


def ray_cli() -> str:
    exe = BIN / "ray"
    return str(exe) if exe.exists() else (shutil.which("ray") or "ray")


def start_cluster(args, token: str, log_dir: Path):
    """(head process, worker process, address); both run ``ray start --block``."""
    port = free_port()
    env = ray_env(token)
    common = ["--block", "--disable-usage-stats", "--object-store-memory", str(300 << 20)]
    head_log = open(log_dir / "ray_head.log", "wb")
    head = subprocess.Popen([ray_cli(), "start", "--head", "--port", str(port), "--num-cpus", str(args.head_cpus),
                             "--include-dashboard", "false", "--temp-dir", str(log_dir / "ray"), *common],
                            env=env, stdout=head_log, stderr=subprocess.STDOUT, start_new_session=True)
    address = f"127.0.0.1:{port}"
    wait_cpus(address, token, args.head_cpus, head, timeout=180)
    worker_log = open(log_dir / "ray_worker.log", "wb")
    worker = subprocess.Popen([ray_cli(), "start", "--address", address, "--num-cpus", str(args.worker_cpus), *common],
                              env=env, stdout=worker_log, stderr=subprocess.STDOUT, start_new_session=True)
    wait_cpus(address, token, args.head_cpus + args.worker_cpus, worker, timeout=180)
    return head, worker, address


def wait_cpus(address: str, token: str, cpus: int, proc, timeout: float) -> None:
    probe = ("import logging, ray; ray.init(address=%r, logging_level=logging.ERROR, log_to_driver=False); "
             "print(int(ray.cluster_resources().get('CPU', 0)), len([n for n in ray.nodes() if n['Alive']]))") % address
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"ray start exited with {proc.returncode}; see its log")
        p = subprocess.run([sys.executable, "-c", probe], env=ray_env(token), capture_output=True, text=True)
        line = (p.stdout.strip().splitlines() or [""])[-1]
        if p.returncode == 0 and line and int(line.split()[0]) >= cpus:
            return
        time.sleep(1.0)
    raise SystemExit(f"the Ray cluster at {address} did not reach {cpus} CPUs in {timeout:.0f} s")


def stop(proc) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)


def run_eval(args, extra, out_json: Path, env: dict) -> dict:
    cmd = [str(BIN / "sim-client") if (BIN / "sim-client").exists() else "sim-client", "eval", "--env", args.env,
           "--in-process", "--episodes", str(args.episodes), "--seed", str(args.seed), "--png-dir", "", "--quiet",
           "--json", str(out_json), *extra]
    if args.targets:
        cmd += ["--targets", args.targets]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stdout}\n{p.stderr}")
    m = re.search(r", ([0-9.]+) s; ", p.stdout)
    doc = json.loads(out_json.read_text())
    return {"cmd": " ".join(cmd), "process_s": wall, "eval_s": float(m.group(1)) if m else None,
            "table": {t: {k: v for k, v in r.items() if k not in TIMING_KEYS} for t, r in doc[args.env].items()},
            "stdout": p.stdout}


def load_avg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="maze2d", help="world (default maze2d)")
    p.add_argument("--targets", default=None, help="comma-separated targets (default: all of the world's)")
    p.add_argument("--episodes", type=int, default=100, help="episodes per target (default 100)")
    p.add_argument("--seed", type=int, default=0, help="first episode seed (default 0)")
    p.add_argument("--head-cpus", type=int, default=1, help="CPUs the head node offers (default 1)")
    p.add_argument("--worker-cpus", type=int, default=1, help="CPUs the worker node offers (default 1)")
    p.add_argument("--pool", action="store_true", help="also run the local pool (--workers 2) for reference")
    p.add_argument("--keep-cluster", action="store_true", help="leave the cluster running and print how to stop it")
    p.add_argument("--json", default=None, help="write the figures here")
    args = p.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))      # stop the cluster on SIGTERM too

    token = secrets.token_hex(32)
    work = Path(tempfile.mkdtemp(prefix="bench_ray_"))
    load0 = load_avg()
    head = worker = None
    try:
        t0 = time.perf_counter()
        head, worker, address = start_cluster(args, token, work)
        up_s = time.perf_counter() - t0
        env = ray_env(token)
        one = run_eval(args, ["--workers", "1"], work / "one.json", env)
        on_ray = run_eval(args, ["--ray", address], work / "ray.json", env)
        pool = run_eval(args, ["--workers", "2"], work / "pool.json", env) if args.pool else None
    finally:
        if not args.keep_cluster:
            for proc in (worker, head):
                if proc is not None:
                    stop(proc)
    load1 = load_avg()
    res = {"episodes_per_target": args.episodes, "env": args.env, "cluster": {
        "head_cpus": args.head_cpus, "worker_cpus": args.worker_cpus, "start_s": round(up_s, 1)},
        "one_worker": {k: v for k, v in one.items() if k != "stdout"},
        "ray": {k: v for k, v in on_ray.items() if k != "stdout"},
        "ratio_process": one["process_s"] / on_ray["process_s"],
        "ratio_eval": (one["eval_s"] / on_ray["eval_s"]) if one["eval_s"] and on_ray["eval_s"] else None,
        "tables_equal": one["table"] == on_ray["table"], "loadavg_before_after": [load0, load1],
        "cpus": os.cpu_count()}
    if pool:
        res["pool"] = {k: v for k, v in pool.items() if k != "stdout"}
        res["pool_tables_equal"] = pool["table"] == one["table"]
    print(f"{args.env}: {args.episodes} episodes per target, in-process planners; Ray cluster: head {args.head_cpus} "
          f"CPU + worker node {args.worker_cpus} CPU (up in {up_s:.0f} s); load average {load0} -> {load1} "
          f"on {os.cpu_count()} CPUs")
    print("\n".join(one["stdout"].strip().splitlines()[:-1]))
    for name, r in (("--workers 1", one), ("--ray", on_ray)) + ((("--workers 2", pool),) if pool else ()):
        print(f"  {name:12s} process {r['process_s']:7.1f} s   eval {r['eval_s'] or float('nan'):7.1f} s")
    print(f"  speed-up of --ray over --workers 1: {res['ratio_process']:.2f}x (process), "
          f"{res['ratio_eval'] or float('nan'):.2f}x (eval); tables equal: {res['tables_equal']}"
          + (f"; pool table equal: {res['pool_tables_equal']}" if pool else ""))
    if args.keep_cluster:
        print(f"cluster left running at {address} (RAY_AUTH_TOKEN={token}); stop it with: "
              f"kill {head.pid} {worker.pid}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=2))
    return 0 if res["tables_equal"] else 1


if __name__ == "__main__":
    sys.exit(main())
