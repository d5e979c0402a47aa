#!/usr/bin/env python3
"""Planner replicas on one machine: throughput with 1 vs 2 replicas, and an evaluation that
survives a replica being SIGKILLed.

    python benchmarks/bench_replicas.py throughput                 # embedded maze2d artifacts, 16 clients
    python benchmarks/bench_replicas.py throughput --fake --fake-delay-ms 20 --fake-per-row-ms 2
    python benchmarks/bench_replicas.py kill --episodes 10         # eval with 2 replicas, undisturbed vs kill -9

Every process is separate: a zenoh router (``python -c`` an in-process router), the replicas
(``planner-server --connect``, one torch thread each) and the clients, so nothing shares a GIL.
It builds that topology on free loopback ports itself, so it takes none of the Zenoh endpoint flags
of the other programs.

throughput: in one run, ``--clients`` client threads (one zenoh session and one ``PlannerClient``
each) send plan requests back to back for ``--duration`` seconds against one replica, then, after
a second replica has come up, against both (fresh clients, which discover both and balance by
power-of-two-choices). Reports plans/s, p50/p99 and the ratio. ``--pin`` gives each replica its own
core (``planner-server --cpus``), leaving the router and the clients free to move.

kill: runs ``sim-client eval`` over Zenoh twice against two replicas with the same seeds: once
undisturbed, once with one replica SIGKILLed ``--kill-after`` seconds into the run. Reports both
tables, whether they are equal (all metrics but the timing ones), and the episode counts.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from shared.zenoh_config import free_port  # noqa: E402

ROUTER = "import sys, time; from shared.zenoh_config import open_router; r = open_router(sys.argv[1]); time.sleep(1e9)"
TIMING_KEYS = {"plan_ms_p50"}


def load_avg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def penv(args):
    return dict(os.environ, PYTHONPATH=str(ROOT), MSTT_FAKE_DELAY_MS=str(args.fake_delay_ms),
                MSTT_FAKE_PER_ROW_MS=str(args.fake_per_row_ms), OMP_WAIT_POLICY="PASSIVE")


def start_router(ep):
    return subprocess.Popen([sys.executable, "-c", ROUTER, ep], cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))


def start_replica(args, ep, rid, prefix):
    cmd = [sys.executable, "-m", "planner_server.cli", "--connect", ep, "--server-id", rid, "--prefix", prefix,
           "--log-level", "WARNING", "--max-batch", str(args.max_batch)]
    if args.fake:
        cmd += ["--planner-factory", f"tests.fakes:fake_{args.env}"]
    else:
        cmd += ["--artifacts", args.artifacts, "--threads", "1"]
    if args.pin:        # replica k on core k-1 (of the cores this process may use), round robin
        cores = sorted(os.sched_getaffinity(0))
        cmd += ["--cpus", str(cores[(int(rid.removeprefix("rep") or 1) - 1) % len(cores)])]
    return subprocess.Popen(cmd, cwd=ROOT, env=penv(args))


def stop(p, sig=signal.SIGTERM):
    if p.poll() is None:
        p.send_signal(sig)
    try:
        p.wait(15)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


def wait_replicas(ep, prefix, env, n, timeout=120.0):
    from sim_client.planner_client import PlannerClient

    pc = PlannerClient(env, ep, prefix=prefix, wait_s=timeout)
    try:
        deadline = time.monotonic() + timeout
        while len(pc.live_planners()) < n:
            if time.monotonic() > deadline:
                raise SystemExit(f"only {pc.live_planners()} of {n} replicas came up")
            time.sleep(0.2)
        return pc.live_planners()
    finally:
        pc.close()


def demo_and_state(env):
    from sim_client.worlds import get_world

    spec = get_world(env).spec
    lo, hi = np.asarray(spec.bounds_low), np.asarray(spec.bounds_high)
    t = np.linspace(0.0, 1.0, 3 * spec.horizon)[:, None]
    demo = lo + (hi - lo) * (0.3 + 0.4 * t)
    state = np.zeros(spec.state_dim, np.float32)
    state[spec.skill_slice[0]:spec.skill_slice[1]] = demo[0]
    return demo, state


def phase(args, ep, prefix, n_clients):
    from sim_client.planner_client import PlannerClient

    demo, state = demo_and_state(args.env)
    pcs = [PlannerClient(args.env, ep, prefix=prefix, wait_s=60, timeout_s=60) for _ in range(n_clients)]
    for pc in pcs:
        pc.wait_for_planner()
    mids = [pc.infer_mask(demo)[0] for pc in pcs]
    lats = [[] for _ in range(n_clients)]
    barrier = threading.Barrier(n_clients + 1)
    stop_at = [float("inf")]

    def work(i):
        for k in range(3):
            pcs[i].plan(state, mask_id=mids[i], seed=k)
        barrier.wait()
        k = 0
        while time.perf_counter() < stop_at[0]:
            t0 = time.perf_counter()
            pcs[i].plan(state, mask_id=mids[i], seed=1000 * i + k)
            lats[i].append((time.perf_counter() - t0) * 1e3)
            k += 1

    threads = [threading.Thread(target=work, args=(i,), daemon=True) for i in range(n_clients)]
    for t in threads:
        t.start()
    barrier.wait()
    t0 = time.perf_counter()
    stop_at[0] = t0 + args.duration
    for t in threads:
        t.join(args.duration + 120)
    wall = time.perf_counter() - t0
    by = {}
    for pc in pcs:
        for k, v in pc.by_replica.items():
            by[k] = by.get(k, 0) + v
        pc.close()
    allv = np.asarray([x for l in lats for x in l])
    return {"clients": n_clients, "plans": int(allv.size), "plans_per_s": allv.size / wall,
            "p50_ms": float(np.percentile(allv, 50)), "p99_ms": float(np.percentile(allv, 99)),
            "by_replica_incl_warmup": by}


def cmd_throughput(args) -> dict:
    ep = f"tcp/127.0.0.1:{free_port()}"
    prefix = f"bench{os.getpid()}"
    procs = [start_router(ep)]
    try:
        time.sleep(0.5)
        procs.append(start_replica(args, ep, "rep1", prefix))
        wait_replicas(ep, prefix, args.env, 1)
        load0 = load_avg()
        one = phase(args, ep, prefix, args.clients)
        procs.append(start_replica(args, ep, "rep2", prefix))
        wait_replicas(ep, prefix, args.env, 2)
        time.sleep(1.0)
        two = phase(args, ep, prefix, args.clients)
        load1 = load_avg()
    finally:
        for p in reversed(procs):
            stop(p)
    res = {"one_replica": one, "two_replicas": two, "ratio": two["plans_per_s"] / one["plans_per_s"],
           "loadavg_before_after": [load0, load1]}
    print(f"{args.clients} clients, {args.duration:.0f} s each, planner {'fake' if args.fake else args.artifacts}, "
          f"max_batch {args.max_batch}{', replicas pinned one per core' if args.pin else ''}, load average {load0} -> {load1} on {os.cpu_count()} CPUs")
    for name, r in (("1 replica ", one), ("2 replicas", two)):
        print(f"  {name}: {r['plans_per_s']:8.1f} plans/s   p50 {r['p50_ms']:7.2f} ms   p99 {r['p99_ms']:7.2f} ms   "
              f"per replica {r['by_replica_incl_warmup']}")
    print(f"  ratio 2/1: {res['ratio']:.2f}")
    return res


def run_eval(args, ep, prefix, out_json, kill=None):
    cmd = [sys.executable, "-m", "sim_client.cli", "eval", "--env", args.env, "--episodes", str(args.episodes),
           "--connect", ep, "--prefix", prefix, "--wait", "60", "--json", str(out_json), "--png-dir", "",
           "--quiet", "--seed", str(args.seed)]
    if args.targets:
        cmd += ["--targets", args.targets]
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, cwd=ROOT, env=penv(args), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    killed_at = None
    if kill is not None:
        try:
            p.wait(args.kill_after)
        except subprocess.TimeoutExpired:
            kill.send_signal(signal.SIGKILL)
            killed_at = time.perf_counter() - t0
    out, _ = p.communicate(timeout=3600)
    if p.returncode != 0:
        raise SystemExit(f"eval failed ({p.returncode}):\n{out}")
    return json.loads(Path(out_json).read_text()), out, time.perf_counter() - t0, killed_at


def table(res, env):
    return {t: {k: v for k, v in r.items() if k not in TIMING_KEYS} for t, r in res[env].items()}


def cmd_kill(args) -> dict:
    import tempfile

    ep = f"tcp/127.0.0.1:{free_port()}"
    prefix = f"bench{os.getpid()}"
    procs = [start_router(ep)]
    tmp = Path(tempfile.mkdtemp(prefix="bench_kill_"))
    try:
        time.sleep(0.5)
        reps = [start_replica(args, ep, f"rep{i}", prefix) for i in (1, 2)]
        procs += reps
        wait_replicas(ep, prefix, args.env, 2)
        calm, out_calm, wall_calm, _ = run_eval(args, ep, prefix, tmp / "calm.json")
        load = load_avg()
        hit, out_hit, wall_hit, killed_at = run_eval(args, ep, prefix, tmp / "kill.json", kill=reps[1])
    finally:
        for p in reversed(procs):
            stop(p)
    a, b = table(calm, args.env), table(hit, args.env)
    eps = {t: (a[t]["episodes"], b[t]["episodes"]) for t in a}
    failovers = out_hit.count("failing over")
    res = {"undisturbed": calm[args.env], "killed": hit[args.env], "tables_equal": a == b,
           "episodes_per_target": eps, "killed_at_s": killed_at, "wall_s": [wall_calm, wall_hit],
           "loadavg": load, "failover_log_lines": failovers}
    print(f"eval {args.env} {args.episodes} episodes/target, seed {args.seed}, 2 replicas, load average {load}")
    print("undisturbed:\n" + "\n".join(out_calm.strip().splitlines()[-(len(a) + 3):]))
    print(f"replica rep2 SIGKILLed at {killed_at if killed_at is None else round(killed_at, 1)} s:\n"
          + "\n".join(out_hit.strip().splitlines()[-(len(b) + 3):]))
    print(f"tables equal (all but timing): {a == b}; episodes per target (undisturbed, killed): {eps}; "
          f"requests failed over after the kill: {failovers}")
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("throughput", "kill"))
    p.add_argument("--env", default="maze2d")
    p.add_argument("--artifacts", default=None, help="default: the embedded artifacts of --env")
    p.add_argument("--fake", action="store_true", help="tests.fakes.FakePlanner instead of artifacts")
    p.add_argument("--fake-delay-ms", type=float, default=20.0)
    p.add_argument("--fake-per-row-ms", type=float, default=2.0)
    p.add_argument("--max-batch", type=int, default=16)
    p.add_argument("--clients", type=int, default=16)
    p.add_argument("--duration", type=float, default=8.0)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--targets", default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--kill-after", type=float, default=8.0)
    p.add_argument("--pin", action="store_true",
                   help="pin replica k to core k-1 (planner-server --cpus); the router and clients stay free")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if args.artifacts is None and not args.fake:
        args.artifacts = str(ROOT / "planner_server" / "embedded" / args.env)
    res = cmd_throughput(args) if args.what == "throughput" else cmd_kill(args)
    res["machine"] = {"cpus": os.cpu_count(), "python": platform.python_version()}
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
