"""The planner service, RemotePlanner and the recorder over real zenoh sessions.

An in-process router listens on a free loopback port; every test uses its own key prefix so tests
never see each other's servers. Every blocking call has a timeout.
"""
from __future__ import annotations

import signal
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import zenoh

from planner_server.methods.base import DemoContext
from planner_server.service import MaskCache, PlannerService
from shared import codec
from shared.protocol import Keys, ProtocolError
from sim_client.worlds import get_world
from shared.zenoh_config import free_port, make_config
from sim_client.recorder import Recorder, load_message, read_index
from sim_client.remote import PlannerTimeout, PlannerUnavailable, RemotePlanner
from tests.fakes import POISON, FakePlanner, demo_for, server_proc, stop

ROOT = Path(__file__).resolve().parents[1]
SPEC = get_world("maze2d").spec
DEMO = demo_for(SPEC)
NONE = zenoh.ConsolidationMode.NONE


def open_client(ep):
    return zenoh.open(make_config("client", connect=[ep], connect_timeout_s=5))


@contextmanager
def serving(ep, planners, **kw):
    s = open_client(ep)
    svc = PlannerService(s, planners, **kw).start()
    try:
        yield svc
    finally:
        svc.close()
        s.close()


def raw_get(session, key, payload=None, timeout=5.0):
    kw = {"consolidation": NONE, "timeout": timeout}
    if payload is not None:
        kw["payload"] = payload
    for r in session.get(key, **kw):
        if r.ok is not None:
            return "ok", codec.decode(r.ok.payload.to_bytes(), limits=codec.Limits(max_bytes=64 << 20))
        return "err", codec.decode(r.err.payload.to_bytes())
    return "none", None


def reference(state, demo, seed, n_candidates=None):
    fp = FakePlanner("maze2d")
    return fp.plan(np.asarray(state, np.float32), fp.encode_demo(demo), seed=seed, n_candidates=n_candidates)


def same_plan(a, b):
    return (np.array_equal(a["observations"], b["observations"]) and np.array_equal(a["actions"], b["actions"])
            and a["token"] == b["token"] and a["n_feasible"] == b["n_feasible"])


def remote(ep, prefix, **kw):
    kw.setdefault("timeout_s", 3.0)
    kw.setdefault("wait_s", 5.0)
    return RemotePlanner("maze2d", connect=ep, prefix=prefix, **kw)


# ---------------------------------------------------------------------------- basics


def test_info_mask_plan_stats_match_in_process(router, prefix):
    with serving(router, [FakePlanner("maze2d")], prefix=prefix) as svc:
        rp = remote(router, prefix)
        try:
            info = rp.info()
            assert info["env"] == "maze2d" and info["horizon"] == 32 and info["state_dim"] == 4
            assert info["action_dim"] == 2 and info["skill_slice"] == [0, 2] and info["codebook_size"] == 240
            assert info["manifest_hash"] == FakePlanner("maze2d").manifest_hash and info["server_id"] == svc.server_id
            assert rp.spec == SPEC
            mask_id, feasible = rp.infer_mask(DEMO)
            ref_mask = FakePlanner("maze2d").encode_demo(DEMO).mask
            assert feasible == np.flatnonzero(ref_mask).tolist()
            state = np.array([1.0, 1.2, 0.0, 0.0])
            out = rp.plan(state, mask_id=mask_id, seed=11, n_candidates=8)
            assert same_plan(out, reference(state, DEMO, 11, 8)) and out["mask_id"] == mask_id
            assert out["observations"].shape == (32, 4) and out["actions"].shape == (32, 2)
            assert set(out["timing"]) >= {"queue_ms", "compute_ms", "server_ms", "batch_size", "client_ms"}
            out2 = rp.plan(state, demo=DEMO, seed=11, n_candidates=8)          # inline demo: same mask id
            assert same_plan(out, out2) and out2["mask_id"] == mask_id
            st = rp.stats()
            assert st["requests"]["plan"] == 2 and st["ok"]["plan"] == 2 and st["mask_cache"]["size"] == 1
            assert st["latency_ms"]["plan_server_ms"]["count"] == 2 and "p99" in st["latency_ms"]["plan_server_ms"]
            assert svc.envs["maze2d"].planner.mask_calls == 1                 # the cache answered the 2nd time
        finally:
            rp.close()


def test_two_concurrent_clients_share_batches_and_get_their_own_answers(router, prefix):
    fp = FakePlanner("maze2d", delay_s=0.03)
    with serving(router, [fp], prefix=prefix, max_batch=8, max_wait_ms=5):
        clients = [remote(router, prefix), remote(router, prefix)]
        results, errors = {}, []

        def work(ci):
            try:
                rp = clients[ci]
                mid, _ = rp.infer_mask(DEMO)
                for k in range(8):
                    state = np.array([1.0 + ci, 1.0 + 0.1 * k, 0.0, 0.0])
                    results[(ci, k)] = (state, rp.plan(state, mask_id=mid, seed=100 * ci + k))
            except BaseException as e:          # pragma: no cover - reported below
                errors.append(e)

        threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(20)
        for c in clients:
            c.close()
        assert not errors and len(results) == 16
        for (ci, k), (state, out) in results.items():
            assert same_plan(out, reference(state, DEMO, 100 * ci + k)), (ci, k)
        assert max(fp.batch_sizes) >= 2, fp.batch_sizes              # the two clients shared forward passes
        assert sum(fp.batch_sizes) == 16


# ---------------------------------------------------------------------------- malformed payloads


def _cases():
    st = np.zeros(4, np.float32)
    e = codec.encode
    plan = {
        "undecodable": (b"\xc1garbage", "undecodable"),
        "no payload": (None, "undecodable"),
        "not a map": (e([1, 2]), "undecodable"),
        "extension type": (b"\xd4\x05\x00", "undecodable"),
        "missing field": (e({"mask_id": "x"}), "missing_field"),
        "unknown field": (e({"state": st, "mask_id": "x", "bogus": 1}), "unknown_field"),
        "wrong shape": (e({"state": np.zeros(3, np.float32), "mask_id": "x"}), "bad_shape"),
        "wrong dtype": (e({"state": np.zeros(4, np.int64), "mask_id": "x"}), "bad_dtype"),
        "array dtype outside whitelist": (codec.encode({"state": {"__nd__": "float16", "shape": [4], "data": b"\0" * 8},
                                                        "mask_id": "x"}), "bad_dtype"),
        "non-finite": (e({"state": np.array([0, np.nan, 0, 0], np.float32), "mask_id": "x"}), "not_finite"),
        "demo of one point": (e({"state": st, "demo": DEMO[:1]}), "demo_too_short"),
        "unknown mask id": (e({"state": st, "mask_id": "0" * 32}), "unknown_mask"),
        "over the size limit": (e({"state": st, "mask_id": "x", "request_id": "y" * 10, "pad": b"\0" * 70_000}),
                                "too_large"),
        "bad value": (e({"state": st, "mask_id": "x", "seed": -3}), "bad_value"),
        "schema mismatch": (e({"state": st, "mask_id": "x", "schema": 42}), "schema_mismatch"),
        "planner failure": (e({"state": np.array([POISON, 0, 0, 0], np.float32), "demo": DEMO}), "internal"),
    }
    mask = {
        "mask undecodable": (b"\x93", "undecodable"),
        "mask missing demo": (e({}), "missing_field"),
        "mask non-finite": (e({"demo": np.full((40, 2), np.inf)}), "not_finite"),
        "mask short": (e({"demo": DEMO[:1]}), "demo_too_short"),
        "mask wrong shape": (e({"demo": np.zeros((40, 5))}), "bad_shape"),
    }
    return plan, mask


def test_every_malformed_payload_class_is_answered_with_its_code(router, prefix):
    from shared.protocol import RequestLimits

    with serving(router, [FakePlanner("maze2d")], prefix=prefix, limits=RequestLimits(max_payload_bytes=64 * 1024)) as svc:
        s = open_client(router)
        try:
            k = Keys(prefix)
            plan, mask = _cases()
            seen = {}
            for name, (payload, code) in plan.items():
                status, body = raw_get(s, k.plan("maze2d"), payload)
                seen[name] = (status, body)
                assert status == "err", (name, status, body)
                assert body["code"] == code and isinstance(body["message"], str), (name, body)
            for name, (payload, code) in mask.items():
                status, body = raw_get(s, k.mask("maze2d"), payload)
                assert status == "err" and body["code"] == code, (name, body)
            # the server is still fine: a good query is answered
            status, body = raw_get(s, k.plan("maze2d"), codec.encode({"state": np.zeros(4, np.float32), "demo": DEMO,
                                                                      "seed": 1}))
            assert status == "ok" and body["observations"].shape == (32, 4)
            st = svc.stats("maze2d")
            assert st["errors"]["unknown_mask"] == 1 and st["errors"]["internal"] == 1
        finally:
            s.close()


def test_a_failing_row_does_not_fail_its_batchmates(router, prefix):
    fp = FakePlanner("maze2d", delay_s=0.05)
    with serving(router, [fp], prefix=prefix, max_batch=8, max_wait_ms=20):
        s = open_client(router)
        try:
            k = Keys(prefix)
            mid = raw_get(s, k.mask("maze2d"), codec.encode({"demo": DEMO}))[1]["mask_id"]
            # occupy the worker so the next requests queue up together
            first = s.get(k.plan("maze2d"), payload=codec.encode({"state": np.zeros(4, np.float32), "mask_id": mid}),
                          consolidation=NONE, timeout=5)
            time.sleep(0.01)
            states = [np.array([POISON if i == 2 else 0.1 * i, 0, 0, 0], np.float32) for i in range(5)]
            hs = [s.get(k.plan("maze2d"), payload=codec.encode({"state": x, "mask_id": mid, "seed": i}),
                        consolidation=NONE, timeout=5) for i, x in enumerate(states)]
            list(first)
            out = []
            for h in hs:
                r = next(iter(h))
                out.append("ok" if r.ok is not None else codec.decode(r.err.payload.to_bytes())["code"])
            assert out == ["ok", "ok", "internal", "ok", "ok"]
            assert max(fp.batch_sizes) >= 2
        finally:
            s.close()


def test_overload_is_an_error_reply_not_a_hang(router, prefix):
    fp = FakePlanner("maze2d", delay_s=0.15)
    with serving(router, [fp], prefix=prefix, max_batch=1, queue_limit=2):
        s = open_client(router)
        try:
            k = Keys(prefix)
            mid = raw_get(s, k.mask("maze2d"), codec.encode({"demo": DEMO}))[1]["mask_id"]
            body = codec.encode({"state": np.zeros(4, np.float32), "mask_id": mid})
            hs = [s.get(k.plan("maze2d"), payload=body, consolidation=NONE, timeout=10) for _ in range(8)]
            codes = []
            for h in hs:
                r = next(iter(h))
                codes.append("ok" if r.ok is not None else codec.decode(r.err.payload.to_bytes())["code"])
            assert "overloaded" in codes and "ok" in codes and set(codes) <= {"ok", "overloaded"}
            assert raw_get(s, k.plan("maze2d"), body)[0] == "ok"
        finally:
            s.close()


# ---------------------------------------------------------------------------- client resilience


def test_no_live_planner_is_a_clear_error(router, prefix):
    rp = remote(router, prefix, wait_s=0.5)
    try:
        with pytest.raises(PlannerUnavailable, match="planner-server"):
            rp.plan(np.zeros(4), demo=DEMO)
    finally:
        rp.close()
    t0 = time.monotonic()
    with pytest.raises(PlannerUnavailable, match="planner-server"):
        RemotePlanner("maze2d", connect=f"tcp/127.0.0.1:{free_port()}", wait_s=0.5)
    assert time.monotonic() - t0 < 5


class SlowFirst(FakePlanner):
    """The first plan_batch call stalls past the client's timeout."""

    def plan_batch(self, *a, **kw):
        if not self.batch_sizes:
            time.sleep(0.8)
        return super().plan_batch(*a, **kw)


def test_a_timed_out_query_is_retried(router, prefix):
    with serving(router, [SlowFirst("maze2d")], prefix=prefix, max_batch=1):
        rp = remote(router, prefix, timeout_s=0.5, retries=3)
        try:
            out = rp.plan(np.zeros(4), demo=DEMO, seed=5)
            assert same_plan(out, reference(np.zeros(4), DEMO, 5))
            assert rp.counters["timeouts"] >= 1 and rp.counters["retries"] >= 1
        finally:
            rp.close()
    rp = remote(router, prefix, timeout_s=0.3, retries=1, wait_s=0.3)
    try:
        with pytest.raises((PlannerTimeout, PlannerUnavailable)):
            rp.plan(np.zeros(4), mask_id="x")
    finally:
        rp.close()


def _episode(rp, steps, on_step=None):
    mid, _ = rp.infer_mask(DEMO)
    state = np.array([1.0, 1.0, 0.0, 0.0])
    outs = []
    for t in range(steps):
        if on_step:
            on_step(t)
        out = rp.plan(state, mask_id=mid, seed=t)
        assert same_plan(out, reference(state, DEMO, t)), t
        outs.append(out)
        state = out["observations"][-1].astype(np.float64)
    return outs


def test_planner_killed_and_restarted_mid_episode(router, prefix):
    procs = [server_proc(["--connect", router], prefix, log_level="WARNING")]
    rp = remote(router, prefix, timeout_s=2.0, wait_s=15.0)
    try:
        def on_step(t):
            if t == 3:                           # kill -9 the planner, bring a new one up a bit later
                procs[0].kill()
                procs[0].wait(5)
                threading.Timer(0.3, lambda: procs.append(server_proc(["--connect", router], prefix, log_level="WARNING"))).start()

        outs = _episode(rp, 8, on_step)
        assert len(outs) == 8
        assert rp.counters["resent_demo"] == 1              # the new server had an empty mask cache
    finally:
        rp.close()
        time.sleep(0.35)
        for p in procs:
            if p.poll() is None:
                assert stop(p) == 0


def test_planner_that_is_its_own_router_restarts_and_clients_reconnect(prefix):
    ep = f"tcp/127.0.0.1:{free_port()}"
    procs = [server_proc(["--listen", ep], prefix, log_level="WARNING")]
    rp = remote(ep, prefix, timeout_s=2.0, wait_s=15.0)
    try:
        def on_step(t):
            if t == 2:
                procs[0].kill()
                procs[0].wait(5)
                procs.append(server_proc(["--listen", ep], prefix, log_level="WARNING"))

        assert len(_episode(rp, 5, on_step)) == 5
    finally:
        rp.close()
        for p in procs:
            if p.poll() is None:
                assert stop(p) == 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_planner_server_shuts_down_cleanly_on_signals(router, prefix, sig):
    p = server_proc(["--connect", router], prefix, log_level="WARNING")
    rp = remote(router, prefix, wait_s=15.0)
    try:
        rp.plan(np.zeros(4), demo=DEMO)
        t0 = time.monotonic()
        assert stop(p, sig) == 0
        assert time.monotonic() - t0 < 5
        out = p.stdout.read().decode()
        assert "Traceback" not in out, out
        time.sleep(0.1)
        assert rp.live_planners() == []             # the liveliness token went with it
    finally:
        rp.close()
        if p.poll() is None:
            p.kill()


def test_close_answers_queued_requests_and_does_not_hang(router, prefix):
    fp = FakePlanner("maze2d", delay_s=0.2)
    s = open_client(router)
    c = open_client(router)
    svc = PlannerService(s, [fp], prefix=prefix, max_batch=1).start()
    try:
        k = Keys(prefix)
        time.sleep(0.1)
        body = codec.encode({"state": np.zeros(4, np.float32), "demo": DEMO})
        hs = [c.get(k.plan("maze2d"), payload=body, consolidation=NONE, timeout=10) for _ in range(4)]
        time.sleep(0.1)
        t0 = time.monotonic()
        svc.close(timeout=3, drain_s=0.1)
        assert time.monotonic() - t0 < 3
        codes = []
        for h in hs:
            r = next(iter(h), None)
            assert r is not None                 # every query got an answer
            codes.append("ok" if r.ok is not None else codec.decode(r.err.payload.to_bytes())["code"])
        assert set(codes) <= {"ok", "shutting_down"} and "shutting_down" in codes
    finally:
        svc.close()
        s.close()
        c.close()


# ---------------------------------------------------------------------------- recorder


def _traj(i):
    rng = np.random.default_rng(i)
    return {"observations": rng.normal(size=(20, 4)).astype(np.float32),
            "actions": rng.uniform(-1, 1, size=(20, 2)).astype(np.float32),
            "rewards": np.zeros(20), "dones": np.zeros(20, bool)}


def test_recorder_loses_nothing_across_a_restart(router, prefix, tmp_path):
    out = tmp_path / "rec"
    pub = remote(router, prefix, run_id="run-a")
    published = {}
    opened = []

    def start_recorder():
        rs = open_client(router)
        opened.append(rs)
        rec = Recorder(rs, out, prefix=prefix, resync_s=0.3, fsync=False)
        opened.append(rec)
        return rec.start()

    try:
        rec = start_recorder()
        time.sleep(0.2)
        published["demo/T1"] = pub.publish_demo(DEMO, demo_id="T1")
        for i in range(5):
            published[str(i)] = pub.publish_traj(i, _traj(i), meta={"success": i % 2 == 0})
        assert pub.flush(5.0)
        rec.close()
        opened[0].close()                         # the recorder is gone ...
        for i in range(5, 10):                    # ... while the run keeps publishing
            published[str(i)] = pub.publish_traj(i, _traj(i))
        rec = start_recorder()                    # a new recorder on the same folder
        for i in range(10, 13):
            published[str(i)] = pub.publish_traj(i, _traj(i))
        assert pub.flush(10.0)
        assert rec.wait_idle(5)
        summary = rec.close()
    finally:
        for x in reversed(opened):
            x.close()
        pub.close(flush=False)

    manifest = pub.published()
    assert manifest["count"] == 13 and manifest["demos"] == {"T1": published["demo/T1"]}
    rows = read_index(out)
    got = {(r["name"] if r["kind"] == "traj" else "demo/" + r["name"]): r["sha256"] for r in rows}
    assert got == published                                       # count and checksums agree
    assert len(rows) == 14                                        # each written exactly once (13 + demo)
    assert summary["counts"]["fetched"] >= 5 and summary["counts"]["conflicts"] == 0
    for r in rows:
        msg = load_message(out / r["file"])                      # re-read and re-verify from disk
        assert msg["sha256"] == r["sha256"]
        assert r["kind"] == "demo" or msg["demo_id"] == "T1"     # each trajectory names its demo
    assert (out / "maze2d" / "run-a" / "demo" / "T1.mpk").is_file()
    again = load_message(out / "maze2d" / "run-a" / "traj" / "7.mpk")
    assert np.array_equal(again["arrays"]["actions"], _traj(7)["actions"])
    assert summary["runs"]["maze2d/run-a"]["missing"] == []


def test_multi_target_run_keeps_each_demo_and_counts_each_message_once(router, prefix, tmp_path):
    """Two sim clients, three targets each (a demo per target): one file per distinct message, no
    conflicts, and a resync or a restart on the same folder writes nothing again. A genuinely
    conflicting republish is kept once, however often catch-up sees it."""
    out = tmp_path / "rec"
    pubs = [remote(router, prefix, run_id=f"sim-{c}") for c in range(2)]
    opened = []

    def start_recorder():
        rs = open_client(router)
        rec = Recorder(rs, out, prefix=prefix, resync_s=0.2, fsync=False)
        opened.extend([rs, rec])
        return rec.start()

    try:
        rec = start_recorder()
        time.sleep(0.2)
        expect = set()
        for c, pub in enumerate(pubs):
            for t, target in enumerate(("T1", "T2", "T3")):
                pub.publish_demo(demo_for(SPEC, seed=10 * c + t), demo_id=target)
                expect.add((f"sim-{c}", "demo", target))
                for i in range(3):
                    pub.publish_traj(f"{target}-{i:04d}", _traj(100 * c + 10 * t + i))
                    expect.add((f"sim-{c}", "traj", f"{target}-{i:04d}"))
        for pub in pubs:
            assert pub.flush(10.0)
        time.sleep(0.5)                               # two more resync rounds see the same manifests
        assert rec.wait_idle(5)
        s1 = rec.write_summary()
        assert s1["counts"]["written"] == len(expect) == 24 and s1["counts"]["conflicts"] == 0
        for c in range(2):
            r = s1["runs"][f"maze2d/sim-{c}"]
            assert r["demos"] == 3 and r["trajectories"] == 9 and r["missing"] == [] and r["conflicts"] == 0
        rows = read_index(out)
        assert {(r["run"], r["kind"], r["name"]) for r in rows} == expect and len(rows) == 24
        for r in rows:
            if r["kind"] == "traj":
                assert load_message(out / r["file"])["demo_id"] == r["name"][:2]
        # a real conflict: the same trajectory name, other content; catch-up keeps offering it
        pubs[0].publish_traj("T1-0000", _traj(999))
        time.sleep(0.8)
        assert rec.wait_idle(5)
        s2 = rec.close()
        assert s2["counts"]["conflicts"] == 1 and s2["counts"]["written"] == 25
        assert len(list((out / "maze2d" / "sim-0" / "traj").glob("T1-0000.conflict-*.mpk"))) == 1
        # a restart on the same folder: nothing is written again, the conflict is not re-fetched
        rec = start_recorder()
        time.sleep(0.6)
        assert rec.wait_idle(5)
        s3 = rec.close()
        assert s3["counts"]["written"] == 0 and s3["counts"]["conflicts"] == 0
        assert s3["runs"]["maze2d/sim-0"]["conflicts"] == 1 and len(read_index(out)) == 25
    finally:
        for x in reversed(opened):
            x.close()
        for pub in pubs:
            pub.close(flush=False)


def test_mask_cache_is_a_bounded_lru():
    c = MaskCache(2)
    e = DemoContext(np.zeros(3, bool), 1)
    c.put("a", e)
    c.put("b", e)
    assert c.get("a") is e                       # a is now the most recent
    c.put("c", e)
    assert "b" not in c and "a" in c and "c" in c and len(c) == 2
    assert c.stats()["evictions"] == 1 and c.stats()["hits"] == 1


# ---------------------------------------------------------------------------- planner-server CLI


def test_cli_zenoh_rules():
    from planner_server.cli import build_parser, zenoh_config_from_args
    from shared.zenoh_config import config_summary

    def summ(*argv):
        return config_summary(zenoh_config_from_args(build_parser().parse_args(list(argv))))

    s = summ()
    assert s["mode"] == "router" and s["listen"] == ["tcp/127.0.0.1:7447"] and s["multicast_scouting"] is False
    s = summ("--connect", "tcp/127.0.0.1:9000")
    assert s["mode"] == "client" and s["connect"] == ["tcp/127.0.0.1:9000"] and s["listen"] == []
    s = summ("--router", "--connect", "tcp/127.0.0.1:9000", "--listen", "tcp/127.0.0.1:9001")
    assert s["mode"] == "router" and s["listen"] == ["tcp/127.0.0.1:9001"] and s["connect"] == ["tcp/127.0.0.1:9000"]
    s = summ("--config", str(ROOT / "compose" / "config" / "server.json5"), "--connect", "tcp/127.0.0.1:9002")
    assert s["mode"] == "client" and s["connect"] == ["tcp/127.0.0.1:9002"]
    assert summ("--scouting")["multicast_scouting"] is True


def test_cli_without_any_artifacts_says_what_to_do(monkeypatch):
    import types

    from planner_server import cli

    from planner_server import methods

    monkeypatch.setattr(methods, "embedded_artifacts", lambda: [])
    with pytest.raises(SystemExit, match="--artifacts"):
        cli.load_planners(cli.build_parser().parse_args([]))
    with pytest.raises(SystemExit, match="not a folder"):
        cli.load_planners(cli.build_parser().parse_args(["--artifacts", "/nonexistent/x"]))
    loaded = cli.load_planners(cli.build_parser().parse_args(["--planner-factory", "tests.fakes:fake_both"]))
    assert sorted(p.info().spec.name for p, _ in loaded) == ["fetch", "maze2d"]


# ---------------------------------------------------------------------------- the real planner


@pytest.mark.slow
def test_real_planner_over_zenoh_matches_in_process(router, prefix, tiny_artifacts):
    """The torch planner behind the service: same masks and, seed for seed, the same options as
    calling it in-process, also when two clients' requests share a batch. With demo progress on,
    the demo's guide travels with its mask_id (the server's mask cache)."""
    from planner_server.methods.mstt.planner import load_planner

    over = {"progress_weight": 200.0}
    served, local = load_planner(tiny_artifacts, over), load_planner(tiny_artifacts, over)
    demo = demo_for(local.spec)
    ctx = local.encode_demo(demo)
    mask = ctx.mask
    assert ctx.data is not None                     # the guide, kept with the mask
    bare = DemoContext(mask=mask, n_windows=ctx.n_windows)
    with serving(router, [served], prefix=prefix, max_batch=8, max_wait_ms=20):
        clients = [remote(router, prefix, timeout_s=30), remote(router, prefix, timeout_s=30)]
        try:
            assert clients[0].info()["manifest_hash"] == local.manifest_hash
            mid, feasible = clients[0].infer_mask(demo)
            assert feasible == np.flatnonzero(mask).tolist()
            outs = {}

            def work(ci):
                for k in range(3):
                    state = np.array([1.0 + 0.5 * ci, 1.0 + 0.3 * k, 0.0, 0.0])
                    outs[(ci, k)] = (state, clients[ci].plan(state, mask_id=mid, seed=10 * ci + k))

            threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
            for t in threads:
                t.start()
            for t in threads:
                t.join(120)
            assert len(outs) == 6
            differs = 0
            for (ci, k), (state, out) in outs.items():
                ref = local.plan(state.astype(np.float32), ctx, seed=10 * ci + k)
                differs += int(not np.array_equal(ref["observations"],
                                                  local.plan(state.astype(np.float32), bare, seed=10 * ci + k)["observations"]))
                assert np.array_equal(out["observations"], ref["observations"]), (ci, k)
                assert np.array_equal(out["actions"], ref["actions"]) and out["token"] == ref["token"]
                assert out["fallback"] == ref["fallback"] and out["n_feasible"] == ref["n_feasible"]
            assert differs > 0          # the guide changed some decisions, so it did travel
            # the ranked candidates, on request: the same as in process, the executed one among them
            state = np.array([1.2, 1.1, 0.0, 0.0])
            out = clients[0].plan(state, mask_id=mid, seed=3, candidates=True)
            ref = local.plan(state.astype(np.float32), ctx, seed=3, candidates=True)["candidates"]
            c = out["candidates"]
            n = local.config.plan.n_candidates
            assert c["observations"].shape == (n, 32, 4) and c["tokens"].shape == c["feasible"].shape == (n,)
            assert np.array_equal(c["observations"], ref["observations"]) and np.array_equal(c["feasible"], ref["feasible"])
            assert np.array_equal(c["feasible"], mask[c["tokens"]])                 # the mask's verdict
            if out["fallback"] is None:
                assert np.array_equal(c["observations"][c["chosen"]], out["observations"])
            assert "candidates" not in clients[0].plan(state, mask_id=mid, seed=3)
        finally:
            for c in clients:
                c.close()
def test_planner_server_cpus_flag_is_parsed_and_checked():
    from planner_server.cli import parse_cpus, pin_cpus

    assert parse_cpus("0") == {0} and parse_cpus("0-2,5") == {0, 1, 2, 5}
    for bad in ("", "a", "3-1", "1-"):
        with pytest.raises(ValueError):
            parse_cpus(bad)
    with pytest.raises(SystemExit, match="not available"):
        pin_cpus("100000")
