"""Results of several runs (sim_client/results.py): files named by run id, written atomically, merged
into one table (pooled over disjoint seeds, counted once over the same seeds, refused otherwise),
concurrent merges losing nothing, and the eval CLI wiring of ``{run}``, ``--merge-into`` and
``sim-client merge``."""
from __future__ import annotations

import json
import multiprocessing
from pathlib import Path

import numpy as np
import pytest

from sim_client.results import MergeError, merge, merge_into
from tests.fakes import FakePlanner


class _FakeInProcess:
    """The in-process planner interface of ``sim_client.evaluate.evaluate`` around a FakePlanner."""

    def __init__(self):
        self.p = FakePlanner("maze2d")

    def info(self):
        return self.p.info().to_dict()

    def mask(self, demo):
        ctx = self.p.encode_demo(demo)
        return ctx, ctx.n_feasible

    def plan_fn(self, handle):
        return lambda state, seed: self.p.plan(state, handle, seed=seed)


def _doc(run, seed, episodes, targets=("T1",), planner=None):
    from sim_client.evaluate import evaluate

    pl = planner or _FakeInProcess()
    res = evaluate("maze2d", list(targets), episodes, pl, seed=seed, progress=False)
    return {"maze2d": res, "meta": {"run": run, "seed": seed, "episodes": episodes, "execution": "open_loop",
                                    "replan_every": None, "n_candidates": None, "demo": "builtin",
                                    "planner": pl.info()}}


def _close(a, b, keys):
    for k in keys:
        assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-9), k


def _episodes(seed, episodes, target="T1"):
    """The records ``evaluate(seed=seed)`` summarizes (its demo is the built-in one drawn with ``seed``)."""
    from sim_client.demos import builtin_demo
    from sim_client.runner import run_episode

    pl = _FakeInProcess()
    mask, _ = pl.mask(builtin_demo("maze2d", target, seed=seed))
    return [run_episode("maze2d", target, pl.plan_fn(mask), seed=seed + i) for i in range(episodes)]


def test_runs_over_disjoint_seeds_pool_into_the_table_of_all_their_episodes():
    from sim_client.evaluate import summarize

    a, b = _doc("a", 0, 2), _doc("b", 2, 4)
    m = merge([a, b])
    got, want = m["maze2d"]["T1"], summarize("maze2d", _episodes(0, 2) + _episodes(2, 4))
    assert got["episodes"] == 6 and got["decisions"] == want["decisions"]
    _close(got, want, ["return_mean", "return_std", "steps_mean", "steps_std", "goal_rate", "fallback_rate"])
    assert got["demo_digest"] == [a["maze2d"]["T1"]["demo_digest"], b["maze2d"]["T1"]["demo_digest"]]
    assert m["meta"]["runs"] == ["a", "b"] and m["meta"]["seeds"]["maze2d"]["T1"] == [[0, 2], [2, 6]]
    assert "plan_ms_p50" in m["meta"]["approximate"]
    assert sorted(m["runs"]) == ["a", "b"]
    again = merge([m, _doc("c", 6, 1)])                 # a merged document brings its runs along
    assert again["meta"]["runs"] == ["a", "b", "c"] and again["maze2d"]["T1"]["episodes"] == 7


def test_the_same_seeds_count_once_and_conflicts_are_refused():
    a = _doc("a", 0, 3)
    b = json.loads(json.dumps(a))
    b["meta"]["run"] = "b"
    b["maze2d"]["T1"]["plan_ms_p50"] += 1.0              # timings may differ
    m = merge([a, b])
    assert m["maze2d"]["T1"]["episodes"] == 3 and m["meta"]["duplicates"] == [["a", "b"]]
    c = json.loads(json.dumps(b))
    c["meta"]["run"] = "c"
    c["maze2d"]["T1"]["return_mean"] += 1.0
    with pytest.raises(MergeError, match="different results"):
        merge([a, c])
    d = json.loads(json.dumps(a))
    d["meta"].update(run="d", seed=1)
    with pytest.raises(MergeError, match="overlap in part"):
        merge([a, d])
    e = json.loads(json.dumps(a))
    e["meta"]["run"] = "e"
    e["meta"]["planner"]["manifest_hash"] = "other"
    with pytest.raises(MergeError, match="different planners"):
        merge([a, e])
    with pytest.raises(MergeError, match="run id"):
        merge([{"maze2d": {}, "meta": {}}])


def _synthetic(run, seed, n):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=n)
    return {"maze2d": {"T1": {"episodes": n, "return_mean": float(x.mean()), "return_std": float(x.std()),
                              "goal_rate": float((x > 0).mean()), "decisions": n}},
            "meta": {"run": run, "seed": seed, "episodes": n, "demo": "builtin", "planner": {"manifest_hash": "h"}}}


def _merge_worker(args):
    path, run, seed = args
    merge_into(path, _synthetic(run, seed, 5))


def test_concurrent_merges_into_one_file_lose_no_run(tmp_path):
    path = tmp_path / "eval" / "merged.json"
    jobs = [(str(path), f"r{i}", 10 * i) for i in range(6)]
    with multiprocessing.get_context("spawn").Pool(3) as pool:
        pool.map(_merge_worker, jobs, chunksize=1)
    doc = json.loads(path.read_text())
    assert doc["meta"]["runs"] == [f"r{i}" for i in range(6)] and doc["maze2d"]["T1"]["episodes"] == 30
    assert not [p for p in path.parent.iterdir() if p.suffix == ".tmp"]          # no half-written file left


def test_eval_names_its_files_by_run_and_merges_them(serve, tmp_path):
    from sim_client import cli

    ep, prefix = serve([FakePlanner("maze2d")])
    base = ["eval", "--env", "maze2d", "--targets", "T1", "--connect", ep, "--prefix", prefix, "--wait", "20",
            "--quiet", "--json", str(tmp_path / "eval" / "{run}.json"), "--merge-into", str(tmp_path / "eval" / "merged.json"),
            "--png-dir", str(tmp_path / "png" / "{run}")]
    assert cli.main(base + ["--run", "one", "--episodes", "2", "--seed", "0"]) == 0
    assert cli.main(base + ["--run", "two", "--episodes", "3", "--seed", "2"]) == 0
    assert sorted(p.name for p in (tmp_path / "eval").glob("*.json")) == ["merged.json", "one.json", "two.json"]
    assert (tmp_path / "png" / "one" / "maze2d_T1.png").is_file() and (tmp_path / "png" / "two").is_dir()
    merged = json.loads((tmp_path / "eval" / "merged.json").read_text())
    assert merged["meta"]["runs"] == ["one", "two"] and merged["maze2d"]["T1"]["episodes"] == 5
    one = json.loads((tmp_path / "eval" / "one.json").read_text())
    assert one["meta"]["run"] == "one" and one["meta"]["seed"] == 0 and one["meta"]["demo"] == "builtin"
    # the same table from the files afterwards (sim-client merge), and from one run over all five seeds
    assert cli.main(["merge", str(tmp_path / "eval" / "one.json"), str(tmp_path / "eval" / "two.json"),
                     "--out", str(tmp_path / "m2.json")]) == 0
    assert json.loads((tmp_path / "m2.json").read_text())["maze2d"] == merged["maze2d"]
    from sim_client.evaluate import summarize

    whole = summarize("maze2d", _episodes(0, 2) + _episodes(2, 3))
    _close(merged["maze2d"]["T1"], whole, ["return_mean", "return_std", "steps_mean", "goal_rate"])
    assert cli.main(base[:-4] + ["--png-dir", "", "--run", "all", "--episodes", "5", "--seed", "0",
                                 "--json", str(tmp_path / "all.json")]) == 0
    assert cli.main(["merge", str(tmp_path / "eval" / "one.json"), str(tmp_path / "all.json")]) == 2     # overlap
