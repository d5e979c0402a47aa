#!/usr/bin/env python3
"""Two linked Zenoh routers, the link cut and restored in the middle of an evaluation.

    python benchmarks/partition.py                          # embedded maze2d artifacts, link closed for 10 s
    python benchmarks/partition.py --mode blackhole         # the link stops carrying bytes (no close)
    python benchmarks/partition.py --fake --episodes 20     # FakePlanner replicas

Side A: router A, two planner replicas, a recorder. Side B: router B, linked to router A through a
TCP proxy (``benchmarks/faults.py: CuttableLink``) that can cut the link: ``close`` closes every
connection through it and refuses new ones (both routers notice at once), ``blackhole`` keeps the
connections but forwards nothing (they notice when the 3 s lease expires). The sim client
(``sim-client eval --connect B --wait 60``) runs on side B.

The evaluation runs twice with the same seeds: undisturbed (the reference), then with the link
cut ``--cut-after`` seconds into it for ``--cut-for`` seconds. A probe session on each side
declares a liveliness token and publishes a heartbeat every 0.1 s; each records when it lost and
regained the other side's token and heartbeats, and when the planner replicas' tokens vanished and
came back as seen from side B. Reports both timelines, the evaluation's wall clock, whether the two
tables are equal (every figure but the plan-time median), and whether the recorder on side A holds
every trajectory the client on side B published in both runs.
"""
from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import faults  # noqa: E402

TIMING_KEYS = {"plan_ms_p50"}


class Probe:
    """A session on one side: a token, a heartbeat, and what it sees of the other side and the replicas."""

    def __init__(self, side: str, ep: str, prefix: str, other: str, env_name: str, t0: float):
        import zenoh

        from shared.protocol import Keys
        from shared.zenoh_config import make_config

        self.side, self.other, self.t0 = side, other, t0
        self.s = zenoh.open(make_config("client", connect=[ep], connect_timeout_s=30))
        self.events: list[tuple[float, str]] = []
        self.beats: list[float] = []
        self._lock = threading.Lock()
        self.token = self.s.liveliness().declare_token(f"{prefix}/probe/{side}")
        self._subs = [
            self.s.liveliness().declare_subscriber(f"{prefix}/probe/{other}", self._on_token, history=True),
            self.s.liveliness().declare_subscriber(Keys(prefix).alive(env_name), self._on_replica, history=True),
            self.s.declare_subscriber(f"{prefix}/probe/{other}/hb", self._on_beat),
        ]
        self.pub = self.s.declare_publisher(f"{prefix}/probe/{side}/hb")
        self._stop = threading.Event()
        threading.Thread(target=self._beat, daemon=True).start()

    def _t(self) -> float:
        return round(time.monotonic() - self.t0, 2)

    def _on_token(self, sample) -> None:
        import zenoh

        what = "appeared" if sample.kind == zenoh.SampleKind.PUT else "vanished"
        with self._lock:
            self.events.append((self._t(), f"side {self.other}'s token {what}"))

    def _on_replica(self, sample) -> None:
        import zenoh

        rid = str(sample.key_expr).rsplit("/", 1)[-1]
        what = "appeared" if sample.kind == zenoh.SampleKind.PUT else "vanished"
        with self._lock:
            self.events.append((self._t(), f"replica {rid} {what}"))

    def _on_beat(self, sample) -> None:
        with self._lock:
            self.beats.append(self._t())

    def _beat(self) -> None:
        while not self._stop.wait(0.1):
            try:
                self.pub.put(b"hb")
            except Exception:
                pass

    def gaps(self, min_gap: float = 0.5) -> list[tuple[float, float]]:
        """(last heartbeat before, first after) for every silence longer than ``min_gap`` seconds."""
        with self._lock:
            b = list(self.beats)
        return [(x, y) for x, y in zip(b, b[1:]) if y - x > min_gap]

    def close(self) -> None:
        self._stop.set()
        time.sleep(0.15)
        self.s.close()


def run_eval(args, ep, prefix, out_json, run_id, log):
    cmd = [sys.executable, "-m", "sim_client.cli", "eval", "--env", args.env, "--episodes", str(args.episodes),
           "--connect", ep, "--prefix", prefix, "--wait", "60", "--json", str(out_json), "--png-dir", "",
           "--quiet", "--seed", str(args.seed), "--run", run_id]
    if args.targets:
        cmd += ["--targets", args.targets]
    return subprocess.Popen(cmd, cwd=faults.ROOT, env=faults.env(), stdout=log, stderr=subprocess.STDOUT)


def table(path, env_name):
    doc = json.loads(Path(path).read_text())
    return {t: {k: v for k, v in r.items() if k not in TIMING_KEYS} for t, r in doc[env_name].items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="maze2d", help="world (default maze2d)")
    p.add_argument("--targets", default="T1", help="targets of the evaluation (default T1)")
    p.add_argument("--episodes", type=int, default=10, help="episodes per target (default 10)")
    p.add_argument("--seed", type=int, default=0, help="first episode seed (default 0)")
    p.add_argument("--fake", action="store_true", help="FakePlanner replicas instead of the embedded artifacts")
    p.add_argument("--mode", choices=("close", "blackhole"), default="close", help="how the link is cut (default close)")
    p.add_argument("--cut-after", type=float, default=5.0, help="seconds into the evaluation (default 5)")
    p.add_argument("--cut-for", type=float, default=10.0, help="seconds the link stays cut (default 10)")
    p.add_argument("--out", default=None, help="folder for logs, results and records (default: a temporary one)")
    p.add_argument("--json", default=None, help="write the report here")
    args = p.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))      # stop every process on SIGTERM too

    out = Path(args.out or tempfile.mkdtemp(prefix="partition_"))
    out.mkdir(parents=True, exist_ok=True)
    prefix = f"part{int(time.time()) % 100000}"
    port_a, port_b = faults.free_port(), faults.free_port()
    ep_a, ep_b = f"tcp/127.0.0.1:{port_a}", f"tcp/127.0.0.1:{port_b}"
    artifacts = None if args.fake else str(faults.ROOT / "planner_server" / "embedded" / args.env)
    logs = {n: open(out / f"{n}.log", "wb") for n in ("router_a", "router_b", "rep1", "rep2", "recorder", "eval_ref", "eval_cut")}
    procs, probes = [], []
    link = None
    t0 = time.monotonic()
    try:
        procs.append(faults.start_router(ep_a, log=logs["router_a"]))
        time.sleep(1.0)
        link = faults.CuttableLink(port_a)
        procs.append(faults.start_router(ep_b, connect=[link.endpoint], log=logs["router_b"]))
        for rid in ("rep1", "rep2"):
            procs.append(faults.start_replica(ep_a, rid, prefix, artifacts=artifacts, fake=args.fake, env_name=args.env,
                                              log=logs[rid]))
        procs.append(faults.start_recorder(ep_a, out / "records", prefix, log=logs["recorder"]))
        up = faults.wait_replicas(ep_b, prefix, args.env, ["rep1", "rep2"])
        ref = run_eval(args, ep_b, prefix, out / "ref.json", "ref", logs["eval_ref"])
        ref.wait(1800)
        if ref.returncode != 0:
            raise SystemExit(f"the reference evaluation failed ({ref.returncode}); see {out / 'eval_ref.log'}")
        time.sleep(1.0)
        t0 = time.monotonic()
        probes = [Probe("A", ep_a, prefix, "B", args.env, t0), Probe("B", ep_b, prefix, "A", args.env, t0)]
        time.sleep(1.0)
        load0 = faults.load_avg()
        ev = run_eval(args, ep_b, prefix, out / "cut.json", "cut", logs["eval_cut"])
        time.sleep(args.cut_after)
        cut_at = time.monotonic() - t0
        link.cut(args.mode)
        time.sleep(args.cut_for)
        restored_at = time.monotonic() - t0
        link.restore()
        ev.wait(1800)
        wall = time.monotonic() - t0
        time.sleep(3.0)                        # the recorder's catch-up period
        load1 = faults.load_avg()
        end = time.monotonic() - t0
    finally:
        for pr in probes:
            pr.close()
        for pr in reversed(procs):
            faults.stop(pr)
        if link is not None:
            link.close()
        for f in logs.values():
            f.close()
    from sim_client.recorder import read_index

    rows = read_index(out / "records")
    trajs = {r: sum(1 for x in rows if x["run"] == r and x["kind"] == "traj") for r in ("ref", "cut")}
    n_targets = len(args.targets.split(",")) if args.targets else None
    eval_ok = ev.returncode == 0
    equal = eval_ok and table(out / "ref.json", args.env) == table(out / "cut.json", args.env)
    res = {"mode": args.mode, "cut_at_s": round(cut_at, 2), "restored_at_s": round(restored_at, 2),
           "replicas_up_s": round(up, 1), "eval_exit": ev.returncode, "eval_wall_s": round(wall, 1),
           "tables_equal": equal, "recorded_trajectories": trajs,
           "expected_trajectories_per_run": args.episodes * n_targets if n_targets else None,
           "side_A": {"events": [e for e in probes[0].events if e[0] <= end], "heartbeat_gaps_from_B": probes[0].gaps()},
           "side_B": {"events": [e for e in probes[1].events if e[0] <= end], "heartbeat_gaps_from_A": probes[1].gaps()},
           "loadavg": [load0, load1], "out": str(out)}
    print(f"partition ({args.mode}) of the A-B link at {res['cut_at_s']} s, restored at {res['restored_at_s']} s, "
          f"during a {args.episodes}-episode {args.env} {args.targets} evaluation on side B "
          f"({'fake' if args.fake else 'embedded'} planners on side A); load average {load0} -> {load1}")
    for side, pr, key in (("A", probes[0], "heartbeat_gaps_from_B"), ("B", probes[1], "heartbeat_gaps_from_A")):
        print(f"  side {side} saw:")
        for t, e in res[f"side_{side}"]["events"]:
            print(f"    {t:7.2f} s  {e}")
        for a, b in res[f"side_{side}"][key]:
            print(f"    no heartbeat from side {'B' if side == 'A' else 'A'} between {a:.2f} s and {b:.2f} s "
                  f"({b - a:.1f} s)")
    print(f"  evaluation: exit {ev.returncode}, {wall:.1f} s; table equal to the undisturbed run: {equal}")
    print(f"  recorder on side A: trajectories per run {trajs} (expected {res['expected_trajectories_per_run']} each)")
    print(f"  logs and results in {out}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=2))
    ok = equal and all(v == res["expected_trajectories_per_run"] for v in trajs.values())
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
