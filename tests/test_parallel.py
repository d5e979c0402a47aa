"""sim_client.parallel: episodes in worker processes give the records one process gives, and
planner-server's --device / --metrics-port / --wait flags are wired."""
from __future__ import annotations

import numpy as np
import pytest

from planner_server.service import PlannerService
from sim_client.worlds import get_world
from shared.zenoh_config import free_port, make_config, open_router
from tests.fakes import FakePlanner, demo_for


def test_worker_processes_give_the_same_episodes_as_one_process():
    import uuid

    import zenoh

    from sim_client.parallel import EpisodePool, worker_spec
    from sim_client.planner_client import PlannerClient
    from sim_client.runner import run_episode

    ep = f"tcp/127.0.0.1:{free_port()}"
    prefix = f"p{uuid.uuid4().hex[:8]}"
    router = open_router(ep)
    s = zenoh.open(make_config("client", connect=[ep], connect_timeout_s=5))
    svc = PlannerService(s, [FakePlanner("maze2d")], prefix=prefix).start()
    pc = PlannerClient("maze2d", ep, prefix=prefix, wait_s=10)
    try:
        spec = get_world("maze2d").spec
        demo = demo_for(spec)
        target = spec.targets[0]
        mid, _ = pc.infer_mask(demo)
        plan_fn = lambda state, seed: pc.plan(state, mask_id=mid, seed=seed)   # noqa: E731
        local = [run_episode("maze2d", target, plan_fn, seed=s_, execution="open_loop") for s_ in (3, 4, 5)]
        spec_w = worker_spec(in_process=False, env="maze2d", n_candidates=None,
                             zenoh={"connect": [ep], "prefix": prefix, "wait": 20}, manifest_hash=pc.manifest_hash)
        done = []
        with EpisodePool(spec_w, workers=2) as pool:
            remote = pool.run([{"env": "maze2d", "target": target, "seed": s_, "demo": demo,
                                "execution": "open_loop", "replan_every": None} for s_ in (3, 4, 5)],
                              progress=done.append)
        assert len(done) == 3 and [r["seed"] for r in remote] == [3, 4, 5]              # job order
        for a, b in zip(local, remote):
            assert np.array_equal(a["states"], b["states"]) and np.array_equal(a["actions"], b["actions"])
            assert a["return"] == b["return"] and a["steps"] == b["steps"] and a["tokens"] == b["tokens"]
            assert a["fallbacks"] == b["fallbacks"]
        # the workers planned too (their own sessions, pinned to the parent's manifest)
        assert svc.stats("maze2d")["ok"]["plan"] == 2 * sum(len(r["tokens"]) for r in local)
    finally:
        pc.close()
        svc.close()
        s.close()
        router.close()
    with pytest.raises(ValueError):
        EpisodePool(spec_w, workers=1)


def test_planner_server_device_metrics_and_wait_flags():
    from planner_server import cli

    a = cli.build_parser().parse_args(["--device", "auto", "--metrics-port", "0", "--wait", "5"])
    assert a.device == "auto" and a.metrics_port == 0 and a.wait == 5.0
    assert cli.build_parser().parse_args([]).wait is None and cli.build_parser().parse_args([]).device == "cpu"
    assert cli.resolve_device("cpu") == "cpu"
    with pytest.raises(SystemExit, match="unknown device 'tpu'"):
        cli.resolve_device("tpu")
    import torch

    if not torch.cuda.is_available():
        assert cli.resolve_device("auto") == "cpu"
        with pytest.raises(SystemExit, match="no CUDA device"):
            cli.resolve_device("cuda")


def test_collect_with_workers_merges_the_parts_into_one_dataset(tmp_path):
    from shared.dataset import load_offline
    from sim_client.data import collect_to_minari
    from sim_client.parallel import worker_seeds
    from sim_client.worlds import get_world

    meta = collect_to_minari("maze2d", tmp_path / "par", steps=3000, seed=5, progress=False, workers=2)
    assert meta["n_steps"] == 3000 and meta["workers"] == 2 and meta["worker_steps"] == [1500, 1500]
    data = load_offline(tmp_path / "par")
    # each worker's part is there as it would be collected alone, and the seam is a dead step
    parts = [get_world("maze2d").collect(steps=1500, seed=s, progress=False)[0] for s in worker_seeds(5, 2)]
    assert data.n_steps == 3001 and int(data.valid.sum()) == 3000 and not data.valid[1500]
    np.testing.assert_allclose(data.observations[:1501], parts[0]["observations"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(data.observations[1501:], parts[1]["observations"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(data.actions[1501:], parts[1]["actions"], rtol=0, atol=1e-6)
    starts = data.window_starts(32)
    assert not np.any((starts <= 1500) & (starts + 32 > 1500))         # no window crosses the seam
    one = collect_to_minari("maze2d", tmp_path / "one", steps=1500, seed=5, progress=False)
    assert one["content_sha256"] != meta["content_sha256"] and "workers" not in one
    np.testing.assert_allclose(load_offline(tmp_path / "one").observations, parts[0]["observations"], atol=1e-6)
