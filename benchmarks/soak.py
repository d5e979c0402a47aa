#!/usr/bin/env python3
"""Soak: two planner replicas, a recorder and a stream of evaluations for N minutes, a replica
SIGKILLed and restarted every few minutes.

    nice -n 10 python benchmarks/soak.py --minutes 30                 # embedded maze2d, a kill every 4 min
    python benchmarks/soak.py --minutes 3 --kill-every 40 --fake      # a short run with FakePlanners

Processes (all separate): a zenoh router, replicas ``rep1`` and ``rep2`` (``planner-server``, one
torch thread each), a recorder (``sim-client record``) and one long-running evaluation client
(this script's ``client`` mode: one zenoh session for the whole soak; round k is a run ``soak-k``
of ``--episodes`` episodes per target over the same seeds, each episode planned over Zenoh and
its trajectory published, so every round must give the same table). Every ``--kill-every``
seconds one replica is SIGKILLed (``--victim``: always ``rep2`` by default, so ``rep1``, the
router, the recorder and the client live through the whole soak; ``alternate`` takes turns) and
started again at once. Every ``--sample-s`` seconds the resident memory (``VmRSS``) of every
process is read.

Reported: rounds and episodes (expected, completed, lost: episodes of a round that failed or
that the recorder does not hold), requests that failed (raised to the client after the
planner client's failover and retries), failovers and other client counters, whether every round
gave the first round's table, plan latency p50/p99/max per minute as the client saw it, the
kills, and per process its RSS at the end of the first ``--warmup-min`` minutes, at the end, and
the growth between (a replica that was killed is reported per incarnation).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402

import faults  # noqa: E402

TIMING_KEYS = {"plan_ms_p50"}


# ---------------------------------------------------------------------------- the client


def client(args) -> int:
    """Rounds of evaluation until ``--until`` (a wall-clock time), one JSON line per round."""
    import zenoh

    from shared.zenoh_config import make_config
    from sim_client.demos import builtin_demo
    from sim_client.evaluate import summarize
    from sim_client.remote import RemotePlanner
    from sim_client.runner import make_world, run_episode

    targets = args.targets.split(",")
    session = zenoh.open(make_config("client", connect=[args.connect], connect_timeout_s=60))
    worlds = {t: make_world(args.env, t) for t in targets}
    demos = {t: builtin_demo(args.env, t, seed=args.seed) for t in targets}
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *a: stop.__setitem__("now", True))
    out = open(args.out, "a", buffering=1)
    k = 0
    while time.time() < args.until and not stop["now"]:
        t_start = time.time()
        line = {"round": k, "t0": t_start, "episodes": 0, "error": None, "table": None}
        lat = []                                    # (wall time, ms) of every plan call
        rp = None
        try:
            rp = RemotePlanner(args.env, session=session, prefix=args.prefix, run_id=f"soak-{k}", wait_s=args.wait,
                               timeout_s=10.0)
            info = rp.info()                       # executed as sim-client eval executes them
            how = {"execution": info.get("execution", "open_loop"), "replan_every": info.get("replan_every"),
                   "tracking": info.get("tracking")}
            table = {}
            for t in targets:
                rp.publish_demo(demos[t], demo_id=t)
                mask_id, _ = rp.infer_mask(demos[t])

                def plan_fn(state, seed, mask_id=mask_id):
                    a = time.perf_counter()
                    try:
                        return rp.plan(state, mask_id=mask_id, seed=seed)
                    finally:
                        lat.append((time.time(), (time.perf_counter() - a) * 1e3))

                eps = []
                for i in range(args.episodes):
                    rec = run_episode(args.env, t, plan_fn, seed=args.seed + i, world=worlds[t], **how)
                    rp.publish_traj(f"{t}-{i:04d}", {x: rec[x] for x in ("states", "actions", "rewards")}, demo_id=t)
                    eps.append(rec)
                    line["episodes"] += 1
                table[t] = {x: v for x, v in summarize(args.env, eps).items() if x not in TIMING_KEYS}
            line["table"] = table
            line["flushed"] = rp.flush(30.0)
        except Exception as e:
            line["error"] = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
        finally:
            if rp is not None:
                line["counters"] = rp.counters
                rp.close(flush=True)
        line["t1"] = time.time()
        line["plans"] = [[round(t, 3), round(ms, 3)] for t, ms in lat]
        out.write(json.dumps(line) + "\n")
        k += 1
    out.close()
    for w in worlds.values():
        w.close()
    session.close()
    return 0


# ---------------------------------------------------------------------------- the driver


def percentile(x, q):
    return float(np.percentile(np.asarray(x), q)) if len(x) else float("nan")


def sample(rss: list, procs: dict, incarnation: dict, t: float) -> None:
    """One memory sample of every process (and of this driver)."""
    for name, pid in [(n, pr.pid) for n, pr in procs.items()] + [("driver", os.getpid())]:
        kb = faults.rss_kb(pid)
        if kb is not None:
            rss.append((round(t, 1), name, incarnation.get(name, 0), pid, kb))


def drive(args) -> int:
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))      # stop every process on SIGTERM too
    out = Path(args.out or tempfile.mkdtemp(prefix="soak_"))
    if out.exists() and any(out.iterdir()):
        raise SystemExit(f"{out} is not empty: the soak counts the records it finds there; give a new --out")
    out.mkdir(parents=True, exist_ok=True)
    prefix = f"soak{int(time.time()) % 100000}"
    ep = f"tcp/127.0.0.1:{faults.free_port()}"
    artifacts = None if args.fake else str(faults.ROOT / "planner_server" / "embedded" / args.env)
    logs = {n: open(out / f"{n}.log", "ab") for n in ("router", "rep1", "rep2", "recorder", "client")}
    extra = {"MSTT_FAKE_DELAY_MS": str(args.fake_delay_ms)} if args.fake else None

    def replica(rid):
        return faults.start_replica(ep, rid, prefix, artifacts=artifacts, fake=args.fake, env_name=args.env,
                                    log=logs[rid], extra_env=extra)

    procs = {"router": faults.start_router(ep, log=logs["router"])}
    time.sleep(1.0)
    procs["rep1"], procs["rep2"] = replica("rep1"), replica("rep2")
    procs["recorder"] = faults.start_recorder(ep, out / "records", prefix, log=logs["recorder"])
    rss: list = []           # (t, name, incarnation, pid, kB)
    incarnation = {"rep1": 0, "rep2": 0}
    kills: list = []
    clientp = None
    load0 = faults.load_avg()
    try:
        faults.wait_replicas(ep, prefix, args.env, ["rep1", "rep2"])
        t0 = time.time()
        until = t0 + 60.0 * args.minutes
        (out / "client.jsonl").unlink(missing_ok=True)
        clientp = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "client", "--connect", ep, "--prefix", prefix,
             "--env", args.env, "--targets", args.targets, "--episodes", str(args.episodes), "--seed", str(args.seed),
             "--until", str(until), "--wait", str(args.wait), "--out", str(out / "client.jsonl")],
            cwd=faults.ROOT, env=faults.env(), stdout=logs["client"], stderr=subprocess.STDOUT)
        procs["client"] = clientp
        next_kill = t0 + args.kill_every
        next_sample = t0
        turn = 0
        while time.time() < until and clientp.poll() is None:
            now = time.time()
            if now >= next_sample:
                sample(rss, procs, incarnation, now - t0)
                next_sample += args.sample_s
            if now >= next_kill:
                victim = "rep2" if args.victim == "rep2" else ("rep1", "rep2")[turn % 2]
                turn += 1
                procs[victim].send_signal(signal.SIGKILL)
                procs[victim].wait(10)
                kills.append({"t": round(time.time() - t0, 1), "replica": victim, "pid": procs[victim].pid})
                procs[victim] = replica(victim)
                incarnation[victim] += 1
                try:
                    kills[-1]["back_after_s"] = round(faults.wait_replicas(ep, prefix, args.env, [victim], timeout=120), 1)
                except SystemExit as e:
                    kills[-1]["back_after_s"] = None
                    kills[-1]["error"] = str(e)
                next_kill += args.kill_every
            time.sleep(0.2)
        # the client finishes the round it is in (it starts none after ``until``)
        clientp.wait(max(60.0, 30.0 * args.episodes))
        time.sleep(args.recorder_grace_s)
        sample(rss, procs, incarnation, time.time() - t0)
    finally:
        for name in ("client", "recorder", "rep1", "rep2", "router"):
            if name in procs:
                faults.stop(procs[name])
        for f in logs.values():
            f.close()
    load1 = faults.load_avg()
    return report(args, out, t0, kills, rss, load0, load1)


def report(args, out: Path, t0: float, kills, rss, load0, load1) -> int:
    from sim_client.recorder import read_index

    rounds = [json.loads(x) for x in (out / "client.jsonl").read_text().splitlines() if x.strip()]
    n_targets = len(args.targets.split(","))
    per_round = args.episodes * n_targets
    recorded: dict = {}
    for r in read_index(out / "records"):
        if r["kind"] == "traj":
            recorded[r["run"]] = recorded.get(r["run"], 0) + 1
    failed_rounds = [r for r in rounds if r["error"]]
    lost_client = sum(per_round - r["episodes"] for r in rounds)
    missing_records = {f"soak-{r['round']}": per_round - recorded.get(f"soak-{r['round']}", 0) for r in rounds
                       if not r["error"] and recorded.get(f"soak-{r['round']}", 0) != per_round}
    ref = next((r["table"] for r in rounds if r["table"]), None)
    differing = [r["round"] for r in rounds if r["table"] and r["table"] != ref]
    counters: dict = {}
    for r in rounds:
        for k, v in (r.get("counters") or {}).items():
            counters[k] = counters.get(k, 0) + v
    plans = [(t - t0, ms) for r in rounds for t, ms in r["plans"]]
    minutes = []
    for m in range(int(np.ceil(args.minutes)) + 1):
        x = [ms for t, ms in plans if m * 60 <= t < (m + 1) * 60]
        if x:
            minutes.append({"minute": m, "plans": len(x), "p50_ms": round(percentile(x, 50), 2),
                            "p99_ms": round(percentile(x, 99), 2), "max_ms": round(max(x), 1),
                            "kills": sum(1 for k in kills if m * 60 <= k["t"] < (m + 1) * 60)})
    warm = 60.0 * args.warmup_min
    mem = []
    for (name, inc) in sorted({(n, i) for _, n, i, _, _ in rss}):
        xs = [(t, kb) for t, n, i, _, kb in rss if n == name and i == inc]
        after = [(t, kb) for t, kb in xs if t >= warm]
        base = after[0] if after else None
        last = xs[-1]
        row = {"process": name, "incarnation": inc, "from_s": xs[0][0], "to_s": last[0], "first_kb": xs[0][1],
               "max_kb": max(kb for _, kb in xs), "end_kb": last[1]}
        if base is not None and last[0] > base[0]:
            row.update(at_warmup_kb=base[1], growth_after_warmup=round((last[1] - base[1]) / base[1], 4))
        mem.append(row)
    long_lived = [m for m in mem if m["incarnation"] == 0 and "growth_after_warmup" in m
                  and not (m["process"] in ("rep1", "rep2") and any(k["replica"] == m["process"] for k in kills))]
    res = {"minutes": args.minutes, "planner": "fake" if args.fake else "embedded " + args.env,
           "episodes_per_round": per_round, "rounds": len(rounds), "failed_rounds": [(r["round"], r["error"]) for r in failed_rounds],
           "episodes_expected": per_round * len(rounds), "episodes_completed": sum(r["episodes"] for r in rounds),
           "episodes_lost": lost_client + sum(missing_records.values()), "missing_in_recorder": missing_records,
           "failed_requests": sum(1 for r in failed_rounds), "client_counters": counters,
           "tables_identical": not differing, "rounds_with_another_table": differing, "kills": kills,
           "latency_per_minute": minutes, "rss": mem,
           "max_growth_long_lived": max((m["growth_after_warmup"] for m in long_lived), default=None),
           "loadavg": [load0, load1], "out": str(out)}
    print(f"soak: {args.minutes:g} min, {res['planner']} planners, 2 replicas, {len(kills)} kills of "
          f"{sorted({k['replica'] for k in kills})}, load average {load0} -> {load1}")
    print(f"  rounds {len(rounds)} x {per_round} episodes: expected {res['episodes_expected']}, completed "
          f"{res['episodes_completed']}, lost {res['episodes_lost']} (failed rounds {len(failed_rounds)}, "
          f"missing in the recorder {sum(missing_records.values())})")
    print(f"  requests failed (raised to the client): {res['failed_requests']}; client counters {counters}")
    print(f"  every round gave the first round's table: {res['tables_identical']}")
    print("  kills: " + ", ".join(f"{k['replica']} at {k['t']:.0f} s (back after {k.get('back_after_s')} s)" for k in kills))
    print("  minute   plans   p50 ms   p99 ms   max ms   kills")
    for m in minutes:
        print(f"  {m['minute']:6d} {m['plans']:7d} {m['p50_ms']:8.2f} {m['p99_ms']:8.2f} {m['max_ms']:8.1f} {m['kills']:7d}")
    print(f"  resident memory (kB; growth from minute {args.warmup_min:g} to the end):")
    for m in mem:
        g = m.get("growth_after_warmup")
        print(f"    {m['process']:9s}#{m['incarnation']} {m['from_s']:7.0f}-{m['to_s']:5.0f} s  first {m['first_kb']:8d}  "
              f"at {args.warmup_min:g} min {m.get('at_warmup_kb', '-')!s:>8}  end {m['end_kb']:8d}  max {m['max_kb']:8d}  "
              f"growth {'-' if g is None else f'{g * 100:+.1f} %'}")
    g = res["max_growth_long_lived"]
    print(f"  largest growth of a process that lived through the soak: {'-' if g is None else f'{g * 100:+.1f} %'}")
    print(f"  logs, client rounds and records in {out}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=2))
    ok = res["episodes_lost"] == 0 and res["failed_requests"] == 0 and res["tables_identical"]
    return 0 if ok else 1


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv[:1] == ["client"]:
        c = argparse.ArgumentParser(prog="soak.py client")
        c.add_argument("--connect", required=True)
        c.add_argument("--prefix", required=True)
        c.add_argument("--env", required=True)
        c.add_argument("--targets", required=True)
        c.add_argument("--episodes", type=int, required=True)
        c.add_argument("--seed", type=int, default=0)
        c.add_argument("--until", type=float, required=True)
        c.add_argument("--wait", type=float, default=60.0)
        c.add_argument("--out", required=True)
        return client(c.parse_args(argv[1:]))
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=30.0, help="how long the evaluations run (default 30)")
    p.add_argument("--kill-every", type=float, default=240.0, help="seconds between replica kills (default 240)")
    p.add_argument("--victim", choices=("rep2", "alternate"), default="rep2",
                   help="which replica is killed: always rep2 (default), or rep1 and rep2 in turn")
    p.add_argument("--env", default="maze2d", help="world (default maze2d)")
    p.add_argument("--targets", default="T1", help="targets of each round (default T1)")
    p.add_argument("--episodes", type=int, default=10, help="episodes per target and round (default 10)")
    p.add_argument("--seed", type=int, default=0, help="first episode seed of every round (default 0)")
    p.add_argument("--fake", action="store_true", help="FakePlanner replicas instead of the embedded artifacts")
    p.add_argument("--fake-delay-ms", type=float, default=5.0, help="with --fake: ms per plan call (default 5)")
    p.add_argument("--wait", type=float, default=60.0, help="the client's wait for a live planner (default 60 s)")
    p.add_argument("--sample-s", type=float, default=10.0, help="seconds between memory samples (default 10)")
    p.add_argument("--warmup-min", type=float, default=5.0,
                   help="memory growth is measured from this minute to the end (default 5)")
    p.add_argument("--recorder-grace-s", type=float, default=5.0, help="wait for the recorder after the last round")
    p.add_argument("--out", default=None, help="folder for logs, rounds and records (default: a temporary one)")
    p.add_argument("--json", default=None, help="write the report here")
    return drive(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
