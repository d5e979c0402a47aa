"""Several planner replicas over real zenoh: discovery, balancing, failover, overload shedding,
manifest pinning, JSON replies, metrics, daemons started before their router, two linked routers.

In-process routers on free loopback ports, a key prefix per test, every wait bounded.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
import urllib.request
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest
import zenoh

from planner_server.service import PlannerService
from shared import codec
from shared.protocol import Keys
from sim_client.worlds import get_world
from shared.zenoh_config import free_port, make_config, open_router
from sim_client.planner_client import ManifestMismatch, PlannerClient
from sim_client.recorder import Recorder, read_index
from sim_client.remote import RemotePlanner
from tests.fakes import FakePlanner, demo_for, server_proc, stop

ROOT = Path(__file__).resolve().parents[1]
SPEC = get_world("maze2d").spec
DEMO = demo_for(SPEC)
NONE = zenoh.ConsolidationMode.NONE


def client_session(ep, timeout=5):
    return zenoh.open(make_config("client", connect=[ep], connect_timeout_s=timeout))


def replica(stack: ExitStack, ep, planner, **kw):
    s = client_session(ep)
    stack.callback(s.close)
    svc = PlannerService(s, [planner], **kw).start()
    stack.callback(svc.close)
    return svc


def reference(state, seed):
    fp = FakePlanner("maze2d")
    return fp.plan(np.asarray(state, np.float32), fp.encode_demo(DEMO), seed=seed)


def same(a, b):
    return np.array_equal(a["observations"], b["observations"]) and a["token"] == b["token"]


def wait_until(cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


# ---------------------------------------------------------------------------- discovery and spread


def test_k_replicas_are_discovered_and_share_the_load(router, prefix):
    with ExitStack() as st:
        svcs = [replica(st, router, FakePlanner("maze2d", delay_s=0.01), prefix=prefix, server_id=f"rep{i}")
                for i in range(3)]
        pc = PlannerClient("maze2d", router, prefix=prefix, timeout_s=3, wait_s=5)
        st.callback(pc.close)
        assert wait_until(lambda: pc.live_planners() == ["rep0", "rep1", "rep2"])
        k = Keys(prefix)
        info = codec.decode(next(iter(pc.session.get(k.replica("maze2d", "rep1", "info"), consolidation=NONE,
                                                     timeout=3))).ok.payload.to_bytes())
        assert info["server_id"] == "rep1" and info["manifest_hash"] == FakePlanner().manifest_hash
        assert set(info["load"]) >= {"queue_depth", "in_flight", "max_batch", "queue_limit", "device"}
        mid, _ = pc.infer_mask(DEMO)
        results = {}

        def work(c):
            for j in range(10):
                state = np.array([1.0 + c, 1.0 + 0.1 * j, 0, 0])
                results[(c, j)] = (state, pc.plan(state, mask_id=mid, seed=10 * c + j))

        threads = [threading.Thread(target=work, args=(c,)) for c in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
        assert len(results) == 40
        for (c, j), (state, out) in results.items():
            assert same(out, reference(state, 10 * c + j)), (c, j)        # whichever replica answered
        served = [s.stats("maze2d")["ok"].get("plan", 0) for s in svcs]
        assert sum(served) == 40 and min(served) >= 5, served              # every replica took a share
        assert pc.by_replica == {f"rep{i}": served[i] for i in range(3)}
        # the demo went inline to each replica that had not seen the mask yet (concurrent first
        # requests may each carry it); each replica inferred the mask once
        assert 2 <= pc.counters["resent_demo"] <= 2 * 4
        assert sum(s.envs["maze2d"].planner.mask_calls for s in svcs) == 3


def test_overload_on_one_replica_is_shed_to_the_other(router, prefix):
    with ExitStack() as st:
        busy = replica(st, router, FakePlanner("maze2d", delay_s=0.3), prefix=prefix, server_id="busy",
                       max_batch=1, queue_limit=1)
        free = replica(st, router, FakePlanner("maze2d"), prefix=prefix, server_id="free")
        clients = [PlannerClient("maze2d", router, prefix=prefix, timeout_s=5, wait_s=5, retries=2)
                   for _ in range(6)]
        for c in clients:
            st.callback(c.close)
        assert wait_until(lambda: len(clients[0].live_planners()) == 2)
        mids = [c.infer_mask(DEMO)[0] for c in clients]
        outs, errors = {}, []

        def work(i):
            try:
                for j in range(3):
                    outs[(i, j)] = clients[i].plan(np.zeros(4), mask_id=mids[i], seed=j)
            except BaseException as e:          # pragma: no cover - reported below
                errors.append(e)

        threads = [threading.Thread(target=work, args=(i,)) for i in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
        assert not errors and len(outs) == 18
        assert all(same(o, reference(np.zeros(4), j)) for (i, j), o in outs.items())
        assert busy.stats("maze2d")["errors"].get("overloaded", 0) >= 1       # it did shed ...
        assert sum(c.counters["overloaded"] for c in clients) >= 1
        assert free.stats("maze2d")["ok"]["plan"] > busy.stats("maze2d")["ok"].get("plan", 0)   # ... to the other


def test_a_run_is_pinned_to_one_manifest(router, prefix, caplog):
    with ExitStack() as st:
        old = FakePlanner("maze2d", version="v1")
        new = FakePlanner("maze2d", version="v2")
        replica(st, router, old, prefix=prefix, server_id="old")
        pinned = PlannerClient("maze2d", router, prefix=prefix, timeout_s=3, wait_s=3)
        st.callback(pinned.close)
        assert pinned.manifest_hash == old.manifest_hash            # pinned to the first replica heard
        replica(st, router, new, prefix=prefix, server_id="new")
        assert wait_until(lambda: len(pinned.live_planners()) == 2)
        with caplog.at_level("WARNING", logger="mstt.planner_client"):
            mid, _ = pinned.infer_mask(DEMO)
            for j in range(8):
                pinned.plan(np.zeros(4), mask_id=mid, seed=j)
        assert set(pinned.by_replica) == {"old"}                    # never mixed with the other artifacts
        assert pinned.replicas()["new"]["usable"] is False
        assert any("not used" in r.getMessage() and "new" in r.getMessage() for r in caplog.records)
        wrong = PlannerClient("maze2d", router, prefix=prefix, timeout_s=2, wait_s=1.0, manifest_hash="0" * 64)
        st.callback(wrong.close)
        with pytest.raises(ManifestMismatch, match="pinned"):
            wrong.plan(np.zeros(4), demo=DEMO, seed=0)


def test_json_replies_for_info_stats_and_errors(router, prefix):
    with ExitStack() as st:
        replica(st, router, FakePlanner("maze2d"), prefix=prefix, server_id="j1")
        s = client_session(router)
        st.callback(s.close)
        k = Keys(prefix)

        def get(sel, payload=None):
            kw = {"consolidation": NONE, "timeout": 3}
            if payload is not None:
                kw["payload"] = payload
            r = next(iter(s.get(sel, **kw)))
            return (r.ok or r.err)

        info = get(k.info("maze2d") + "?format=json")
        assert "json" in str(info.encoding)
        body = json.loads(info.payload.to_bytes())
        assert body["env"] == "maze2d" and body["server_id"] == "j1" and body["load"]["queue_depth"] == 0
        stats = json.loads(get(k.replica("maze2d", "j1", "stats") + "?format=json").payload.to_bytes())
        assert stats["server_id"] == "j1" and "latency_ms" in stats
        err = get(k.plan("maze2d") + "?format=json", b"\xc1")
        assert json.loads(err.payload.to_bytes())["code"] == "undecodable"
        assert codec.decode(get(k.info("maze2d")).payload.to_bytes())["env"] == "maze2d"   # msgpack by default


def test_metrics_endpoint_is_scraped(router, prefix):
    from planner_server.metrics import ServiceMetrics

    with ExitStack() as st:
        m = ServiceMetrics(port=0)
        st.callback(m.close)
        replica(st, router, FakePlanner("maze2d"), prefix=prefix, server_id="m1", metrics=m)
        pc = PlannerClient("maze2d", router, prefix=prefix, timeout_s=3, wait_s=5)
        st.callback(pc.close)
        for j in range(5):
            pc.plan(np.zeros(4), demo=DEMO, seed=j)
        with pytest.raises(Exception):
            pc.plan(np.zeros(4), mask_id="0" * 32, seed=0)           # an error reply, counted by code
        text = urllib.request.urlopen(f"http://127.0.0.1:{m.port}/metrics", timeout=5).read().decode()

        def value(pattern):
            found = re.search(pattern + r" ([0-9.e+-]+)", text)
            assert found, pattern
            return float(found.group(1))

        assert value(r'mstt_request_duration_seconds_count\{env="maze2d",kind="plan",outcome="ok"\}') == 5
        assert value(r'mstt_errors_total\{code="unknown_mask",env="maze2d"\}') == 1
        assert value(r'mstt_batch_size_count\{env="maze2d"\}') == 5
        assert value(r'mstt_compute_seconds_count\{env="maze2d",outcome="ok"\}') == 5
        assert value(r'mstt_queue_wait_seconds_count\{env="maze2d",outcome="ok"\}') == 5
        assert value(r'mstt_queue_depth\{env="maze2d"\}') == 0 and value(r'mstt_in_flight\{env="maze2d"\}') == 0
        assert value(r'mstt_build_info\{device="cpu",env="maze2d",manifest_hash="%s",server_id="m1",'
                     r'server_version="[^"]+"\}' % FakePlanner().manifest_hash) == 1


# ---------------------------------------------------------------------------- failures of processes


def test_replica_killed_mid_query_fails_over_without_losing_the_request(router, prefix):
    slow = server_proc(["--connect", router, "--server-id", "slow"], prefix, env={"MSTT_FAKE_DELAY_MS": "1500"})
    with ExitStack() as st:
        st.callback(lambda: slow.poll() is None and slow.kill())
        pc = PlannerClient("maze2d", router, prefix=prefix, timeout_s=5, wait_s=15)
        st.callback(pc.close)
        pc.wait_for_planner()
        mid, _ = pc.infer_mask(DEMO)
        result = {}
        t = threading.Thread(target=lambda: result.setdefault("out", pc.plan(np.zeros(4), mask_id=mid, seed=3)))
        t.start()
        time.sleep(0.4)                         # the request is out, on the only replica there is
        replica(st, router, FakePlanner("maze2d"), prefix=prefix, server_id="fast")
        assert wait_until(lambda: "fast" in pc.live_planners())
        slow.kill()                             # SIGKILL while it computes
        t.join(15)
        assert same(result["out"], reference(np.zeros(4), 3))
        assert pc.by_replica == {"fast": 1}                  # "slow" never answered: it died computing
        assert pc.counters["failovers"] >= 1 and pc.counters["resent_demo"] == 1   # the demo went to "fast"


def test_server_and_recorder_started_before_their_router(prefix, tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    srv = server_proc(["--connect", ep, "--server-id", "early"], prefix)
    rec = subprocess.Popen([sys.executable, "-m", "sim_client.cli", "record", "--out", str(tmp_path / "rec"),
                            "--connect", ep, "--prefix", prefix, "--resync-s", "0.3", "--no-fsync"],
                           cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    logs = {srv: [], rec: []}
    for proc, lines in logs.items():
        threading.Thread(target=lambda p=proc, l=lines: [l.append(x.decode()) for x in iter(p.stdout.readline, b"")],
                         daemon=True).start()
    tried = {srv: r"planner-server: try \d+ to reach .* failed", rec: r"sim-client record: try \d+ to reach .* failed"}
    try:
        # both are up and have failed at least one try to reach the router, which is not there yet
        assert wait_until(lambda: all(any(re.search(tried[p], x) for x in logs[p]) for p in logs), 60), logs
        assert srv.poll() is None and rec.poll() is None
        r = open_router(ep)
        try:
            with RemotePlanner("maze2d", connect=ep, prefix=prefix, wait_s=20, timeout_s=5, run_id="late") as rp:
                out = rp.plan(np.zeros(4), demo=DEMO, seed=1)
                assert same(out, reference(np.zeros(4), 1)) and rp.live_planners() == ["early"]
                rp.publish_demo(DEMO, demo_id="T1")
                rp.publish_traj("T1-0000", {"actions": out["actions"]})
                deadline = time.monotonic() + 15
                while not rp.flush(1.0) or not read_index(tmp_path / "rec"):
                    assert time.monotonic() < deadline, "the recorder never caught up"
            assert stop(srv) == 0 and stop(rec) == 0
        finally:
            r.close()
        assert {(x["kind"], x["name"]) for x in read_index(tmp_path / "rec")} == {("demo", "T1"), ("traj", "T1-0000")}
    finally:
        for p in (srv, rec):
            if p.poll() is None:
                p.kill()
                p.wait(5)


def test_two_linked_routers_replicas_on_one_clients_on_the_other(prefix, tmp_path):
    ep_a, ep_b = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    lease = {"transport/link/tx/lease": 2000, "transport/link/tx/keep_alive": 4}
    with ExitStack() as st:
        ra = zenoh.open(make_config("router", listen=[ep_a], connect=[], extra=lease))
        st.callback(ra.close)
        rb = zenoh.open(make_config("router", listen=[ep_b], connect=[ep_a], extra=lease))
        st.callback(rb.close)
        svcs = [replica(st, ep_a, FakePlanner("maze2d"), prefix=prefix, server_id=f"h1-{i}") for i in range(2)]
        rs = client_session(ep_b)
        st.callback(rs.close)
        recorder = Recorder(rs, tmp_path / "rec", prefix=prefix, resync_s=0.3, fsync=False).start()
        st.callback(recorder.close)
        rp = RemotePlanner("maze2d", connect=ep_b, prefix=prefix, wait_s=10, timeout_s=5, run_id="h2")
        st.callback(rp.close)
        assert wait_until(lambda: rp.live_planners() == ["h1-0", "h1-1"], 10)
        mid, _ = rp.infer_mask(DEMO)
        for j in range(10):
            assert same(rp.plan(np.zeros(4), mask_id=mid, seed=j), reference(np.zeros(4), j))
        assert set(rp.planner.by_replica) == {"h1-0", "h1-1"}          # both replicas served, across routers
        rp.publish_demo(DEMO, demo_id="T1")
        rp.publish_traj("T1-0000", {"actions": np.zeros((3, 2), np.float32)})
        assert rp.flush(10.0)
        assert len(recorder.have()) == 2
        assert sum(s.stats("maze2d")["ok"]["plan"] for s in svcs) == 10


def test_a_token_vanishing_mid_query_cancels_it_and_fails_over(router, prefix):
    with ExitStack() as st:
        slow = replica(st, router, FakePlanner("maze2d", delay_s=2.0), prefix=prefix, server_id="slow")
        pc = PlannerClient("maze2d", router, prefix=prefix, timeout_s=10, wait_s=5)
        st.callback(pc.close)
        mid, _ = pc.infer_mask(DEMO)                       # only "slow" is there: it computes the mask
        result = {}
        t = threading.Thread(target=lambda: result.setdefault("out", pc.plan(np.zeros(4), mask_id=mid, seed=4)))
        t.start()
        assert wait_until(lambda: slow.envs["maze2d"].in_flight == 1)      # the request is on "slow"
        replica(st, router, FakePlanner("maze2d"), prefix=prefix, server_id="fast")
        assert wait_until(lambda: "fast" in pc.live_planners())
        t0 = time.monotonic()
        slow.envs["maze2d"].token.undeclare()               # its token goes; the process stays, busy
        t.join(5)
        assert not t.is_alive() and time.monotonic() - t0 < 1.5          # not the 2 s "slow" still needs
        assert same(result["out"], reference(np.zeros(4), 4))
        assert pc.counters["vanished"] == 1 and pc.counters["failovers"] == 1 and pc.by_replica == {"fast": 1}
        slow.envs["maze2d"].token = None
