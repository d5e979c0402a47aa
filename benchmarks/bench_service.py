#!/usr/bin/env python3
"""Planner service benchmarks: Zenoh overhead, and throughput / p99 under concurrency with and
without batching.

    python benchmarks/bench_service.py --fake                        # FakePlanner (no torch)
    python benchmarks/bench_service.py --fake --fake-delay-ms 5 --fake-per-row-ms 0.5
    python benchmarks/bench_service.py --artifacts runs/maze2d --threads 1
    python benchmarks/bench_service.py --artifacts runs/maze2d --threads 1 --server-cpus 1

1. latency: the same plan query answered in-process (``planner.plan``) and over Zenoh
   (``RemotePlanner.plan`` -> ``planner-server`` in another process, which is its own router), one
   query at a time, in one run, alternating in blocks of ``--block`` queries (``--block 0``: the
   in-process phase first, then Zenoh): p50 / p99 and the Zenoh overhead (difference of the
   medians). ``OMP_WAIT_POLICY=PASSIVE`` unless set.
2. throughput: 1, 4 and 16 concurrent clients (threads, one zenoh session each) for ``--duration``
   seconds against a server with batching (``--max-batch 16``) and without (``--max-batch 1``):
   completed plans per second, p50 / p99 latency and the mean batch size the server saw.

Before and after the latency phase it prints the host's speed at that moment (GFLOPS of float32
320 x 384 x 384 products through 12 weight matrices on one thread,
``planner_server.devices.product_gflops``): a shared machine's speed moves by up to 2x within
minutes, so figures from two runs compare only beside it, and only partly: on the AVX2 host a
FetchReach decision's time moved by up to 1.6x in two minutes while this figure moved by 1.2x
(correlation -0.2 to -0.6 in two samples of 120 and 150 decisions' medians).

The server runs as ``python -m planner_server.cli`` (its own router on a free 127.0.0.1 port), so
server and clients do not share a GIL. The benchmark builds that topology itself, so it takes none
of the Zenoh endpoint flags of the other programs (``--connect``/``--listen``/``--config``). The FakePlanner's cost model (``--fake-delay-ms`` per
``plan_batch`` call plus ``--fake-per-row-ms`` per row, spent in ``time.sleep`` which releases
the GIL like torch) stands in for a batched forward pass.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# idle OpenMP threads sleep instead of spinning: server and clients share the cores
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from sim_client.worlds import get_world  # noqa: E402
from shared.cliargs import add_threads  # noqa: E402
from shared.zenoh_config import free_port  # noqa: E402


def pct(a, q):
    return float(np.percentile(np.asarray(a, dtype=np.float64), q)) if len(a) else float("nan")


def demo_for(spec, T=None):
    T = T or 3 * spec.horizon
    lo, hi = np.asarray(spec.bounds_low), np.asarray(spec.bounds_high)
    t = np.linspace(0.0, 1.0, T)[:, None]
    return lo + (hi - lo) * (0.3 + 0.4 * t)


def start_server(args, ep, max_batch):
    env = dict(os.environ, PYTHONPATH=str(ROOT), MSTT_FAKE_DELAY_MS=str(args.fake_delay_ms),
               MSTT_FAKE_PER_ROW_MS=str(args.fake_per_row_ms))
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    cmd = [sys.executable, "-m", "planner_server.cli", "--listen", ep, "--log-level", "WARNING",
           "--max-batch", str(max_batch), "--max-wait-ms", str(args.max_wait_ms)]
    if args.fake:
        cmd += ["--planner-factory", f"tests.fakes:fake_{args.env}"]
    else:
        cmd += ["--artifacts", args.artifacts]
    if args.threads:
        cmd += ["--threads", str(args.threads)]
    if args.server_cpus:
        cmd += ["--cpus", args.server_cpus]
    return subprocess.Popen(cmd, cwd=ROOT, env=env)


def stop_server(p):
    p.terminate()
    try:
        p.wait(15)
    except subprocess.TimeoutExpired:
        p.kill()


def host_speed(args):
    """GFLOPS of ``planner_server.devices.product_gflops`` on one thread (None with --fake)."""
    if args.fake:
        return None
    import torch

    from planner_server.devices import product_gflops

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return product_gflops()
    finally:
        torch.set_num_threads(n)


def local_planner(args):
    if args.fake:
        from tests.fakes import FakePlanner

        return FakePlanner(args.env, delay_s=args.fake_delay_ms / 1e3, per_row_s=args.fake_per_row_ms / 1e3)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    from planner_server.methods import load_planner

    return load_planner(args.artifacts)


def bench_latency(args, ep, spec, demo):
    from sim_client.remote import RemotePlanner

    planner = local_planner(args)
    ctx = planner.encode_demo(demo)                     # what the server keeps of the demo
    state = np.zeros(spec.state_dim, np.float32)
    state[spec.skill_slice[0]:spec.skill_slice[1]] = demo[0]
    rp = RemotePlanner(args.env, connect=ep, wait_s=60, timeout_s=30)
    mid, _ = rp.infer_mask(demo)
    info = rp.info()
    local, remote, server = [], [], []
    n, w = args.queries, args.warmup
    # in blocks of --block queries, alternately in process and over Zenoh (the first 3 of a block
    # not counted), so that both see the same phases of a shared host's speed, which moves by up to
    # 2x within minutes; --block 0: one phase after the other. Idle OpenMP threads sleep
    # (OMP_WAIT_POLICY=PASSIVE, above), so one process's threads do not spin into the other's turn.
    blk = args.block if args.block > 0 else n
    skip = 3 if args.block > 0 else 0

    def local_call(i):
        t0 = time.perf_counter()
        planner.plan(state, ctx, seed=i)
        return (time.perf_counter() - t0) * 1e3

    def remote_call(i):
        t1 = time.perf_counter()
        out = rp.plan(state, mask_id=mid, seed=i)
        return (time.perf_counter() - t1) * 1e3, out["timing"]["server_ms"]

    try:
        for i in range(w):
            local_call(i)
            remote_call(i)
        i = w
        while len(local) < n or len(remote) < n:
            for j in range(blk + skip):
                ms = local_call(i + j)
                if j >= skip and len(local) < n:
                    local.append(ms)
            time.sleep(0.005)
            for j in range(blk + skip):
                ms, srv_ms = remote_call(i + j)
                if j >= skip and len(remote) < n:
                    remote.append(ms)
                    server.append(srv_ms)
            time.sleep(0.005)
            i += blk + skip
        st = rp.stats()["latency_ms"]
    finally:
        rp.close(flush=False)
    res = {"in_process": {"p50": pct(local, 50), "p99": pct(local, 99)},
           "zenoh": {"p50": pct(remote, 50), "p99": pct(remote, 99)},
           "server_side": {"p50": pct(server, 50), "p99": pct(server, 99)},
           "server_breakdown_p50": {k: st[k].get("p50") for k in ("plan_queue_ms", "plan_compute_ms", "plan_server_ms")},
           "queries": n,
           # where the server ran and how it sampled (its info reply: shared.hostinfo.host_info)
           "server_host": dict(info.get("host") or {}, dtype=info.get("sample_dtype", "n/a")),
           "sampler": {k: info.get(k) for k in ("n_candidates", "sample_steps", "sampler", "sample_dtype")}}
    res["overhead_p50_ms"] = res["zenoh"]["p50"] - res["in_process"]["p50"]
    # the same difference against the planner's time inside the server process (free of the
    # process-to-process differences in compute speed that a shared machine shows)
    res["service_overhead_p50_ms"] = res["zenoh"]["p50"] - (res["server_breakdown_p50"]["plan_compute_ms"] or 0.0)
    res["overhead_p99_ms"] = res["zenoh"]["p99"] - res["in_process"]["p99"]
    return res


def bench_concurrency(args, ep, spec, demo, clients):
    from sim_client.remote import RemotePlanner

    rps = [RemotePlanner(args.env, connect=ep, wait_s=60, timeout_s=60) for _ in range(clients)]
    mids = [rp.infer_mask(demo)[0] for rp in rps]
    state = np.zeros(spec.state_dim, np.float32)
    state[spec.skill_slice[0]:spec.skill_slice[1]] = demo[0]
    lats = [[] for _ in range(clients)]
    start = threading.Barrier(clients + 1)
    stop_at = [0.0]

    def work(i):
        rp, mid = rps[i], mids[i]
        for k in range(3):               # warm-up
            rp.plan(state, mask_id=mid, seed=k)
        start.wait()
        k = 0
        while time.perf_counter() < stop_at[0]:
            t0 = time.perf_counter()
            rp.plan(state, mask_id=mid, seed=1000 * i + k)
            lats[i].append((time.perf_counter() - t0) * 1e3)
            k += 1

    threads = [threading.Thread(target=work, args=(i,), daemon=True) for i in range(clients)]
    for t in threads:
        t.start()
    stop_at[0] = time.perf_counter() + 1e9
    stats_rp = RemotePlanner(args.env, connect=ep, wait_s=60, timeout_s=60)
    start.wait()
    before = stats_rp.stats()
    t0 = time.perf_counter()
    stop_at[0] = t0 + args.duration
    for t in threads:
        t.join(args.duration + 120)
    wall = time.perf_counter() - t0
    after = stats_rp.stats()
    stats_rp.close(flush=False)
    for rp in rps:
        rp.close(flush=False)
    allv = [x for l in lats for x in l]
    d_batches = after["batches"] - before["batches"]
    d_rows = after["batch_rows"] - before["batch_rows"]
    return {"clients": clients, "plans": len(allv), "throughput_per_s": len(allv) / wall,
            "p50_ms": pct(allv, 50), "p99_ms": pct(allv, 99),
            "mean_batch": (d_rows / d_batches) if d_batches else 0.0}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--fake", action="store_true", help="use tests.fakes.FakePlanner")
    src.add_argument("--artifacts", help="an artifact folder (real planner; imports torch)")
    p.add_argument("--env", default="maze2d")
    p.add_argument("--fake-delay-ms", type=float, default=0.0, help="FakePlanner cost per plan_batch call")
    p.add_argument("--fake-per-row-ms", type=float, default=0.0, help="FakePlanner cost per row")
    p.add_argument("--queries", type=int, default=500, help="latency: measured queries")
    p.add_argument("--warmup", type=int, default=50)
    p.add_argument("--block", type=int, default=25,
                   help="latency: queries per block, alternately in process and over Zenoh (0: two phases)")
    p.add_argument("--duration", type=float, default=3.0, help="throughput: seconds per configuration")
    p.add_argument("--clients", default="1,4,16")
    p.add_argument("--max-wait-ms", type=float, default=2.0)
    add_threads(p, None, help="torch threads of the in-process planner and of the server (--threads) (default: torch's)")
    p.add_argument("--server-cpus", default=None,
                   help="planner-server --cpus LIST (pin the server; the in-process phase stays unpinned)")
    p.add_argument("--skip-throughput", action="store_true")
    p.add_argument("--json", help="write the results here")
    args = p.parse_args(argv)
    if args.artifacts:
        spec_name = json.loads((Path(args.artifacts) / "config.json").read_text()).get("spec", {}).get("name")
        args.env = spec_name or args.env
    spec = get_world(args.env).spec
    demo = demo_for(spec)
    from shared.hostinfo import host_info

    results = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                           "platform": platform.platform(), **host_info()},
               "planner": "fake" if args.fake else args.artifacts, "env": args.env,
               "fake_cost_ms": {"per_call": args.fake_delay_ms, "per_row": args.fake_per_row_ms} if args.fake else None}

    before = host_speed(args)
    ep = f"tcp/127.0.0.1:{free_port()}"
    srv = start_server(args, ep, 16)
    try:
        lat = bench_latency(args, ep, spec, demo)
        results["latency_ms"] = lat
        speed = None if before is None else {"before": before, "after": host_speed(args)}
        if speed is not None:
            results["host_speed_gflops"] = speed
        from shared.hostinfo import describe

        sp = lat["sampler"]
        print(f"server ran on: {describe(lat['server_host'])}"
              + (f"; {sp['n_candidates']} candidates x {sp['sample_steps']} {sp['sampler']} steps"
                 if sp.get("sampler") else ""))
        if speed is not None:
            print(f"host speed: float32 320x384x384 products (12 weights) at {speed['before']:.0f} GFLOPS before the latency "
                  f"phase, {speed['after']:.0f} after (one thread; it moves between runs)")
        print(f"latency, one query at a time ({lat['queries']} queries):")
        print(f"  in-process   p50 {lat['in_process']['p50']:7.3f} ms   p99 {lat['in_process']['p99']:7.3f} ms")
        print(f"  over zenoh   p50 {lat['zenoh']['p50']:7.3f} ms   p99 {lat['zenoh']['p99']:7.3f} ms   "
              f"(server side p50 {lat['server_side']['p50']:.3f} ms)")
        b = lat["server_breakdown_p50"]
        print(f"  server stats (all queries): p50 total {b['plan_server_ms']:.3f} ms = queue {b['plan_queue_ms']:.3f} "
              f"+ plan_batch {b['plan_compute_ms']:.3f} + decode/encode/reply")
        print(f"  overhead     p50 {lat['overhead_p50_ms']:7.3f} ms   p99 {lat['overhead_p99_ms']:7.3f} ms   "
              f"(zenoh p50 - server plan_batch p50: {lat['service_overhead_p50_ms']:.3f} ms)", flush=True)
        if not args.skip_throughput:
            results["throughput"] = {"batching": []}
            for c in [int(x) for x in args.clients.split(",")]:
                results["throughput"]["batching"].append(bench_concurrency(args, ep, spec, demo, c))
    finally:
        stop_server(srv)
    if not args.skip_throughput:
        ep = f"tcp/127.0.0.1:{free_port()}"
        srv = start_server(args, ep, 1)
        try:
            results["throughput"]["no_batching"] = [bench_concurrency(args, ep, spec, demo, int(c))
                                                    for c in args.clients.split(",")]
        finally:
            stop_server(srv)
        print(f"throughput ({args.duration:.0f} s per row; max_batch 16 vs 1):")
        print("  clients | batching: plans/s   p50 ms   p99 ms  mean batch | no batching: plans/s   p50 ms   p99 ms")
        for a, b in zip(results["throughput"]["batching"], results["throughput"]["no_batching"]):
            print(f"  {a['clients']:7d} | {a['throughput_per_s']:17.1f} {a['p50_ms']:8.2f} {a['p99_ms']:8.2f} "
                  f"{a['mean_batch']:11.2f} | {b['throughput_per_s']:20.1f} {b['p50_ms']:8.2f} {b['p99_ms']:8.2f}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
