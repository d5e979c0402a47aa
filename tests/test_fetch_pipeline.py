"""FetchReach end to end on a tiny configuration: collect -> mstt-train --tiny -> sim-client eval.

The same stack as Maze2D (no Fetch branches in the method): a 3k-step Source dataset, the tiny
preset, two in-process episodes in the Target world with the built-in demo and with a demo file
drawn at 5 cm spacing, checking the JSON keys (with Fetch's cost_mean / failure_rate) and the PNG.
"""
import json

import numpy as np
import pytest


@pytest.fixture(scope="module")
def fetch_tiny(tmp_path_factory):
    from planner_server.train_cli import main as train_main
    from sim_client.data import collect_to_minari

    root = tmp_path_factory.mktemp("fetch")
    meta = collect_to_minari("fetch", root / "data", steps=3000, seed=0, progress=False)
    assert meta["n_steps"] == 3000
    assert train_main(["--env", "fetch", "--data", str(root / "data"), "--out", str(root / "art"),
                       "--tiny", "--quiet"]) == 0
    return root


def test_tiny_artifacts_are_fetch(fetch_tiny):
    from planner_server.methods.mstt.planner import load_planner

    p = load_planner(fetch_tiny / "art")
    assert p.spec.name == "fetch" and p.spec.horizon == 8 and p.codebook_size == 240
    assert p.config.plan.replan_every == 3 and p.config.critic.dead_end == "min_return"
    assert p.config.critic.known_reward and p.config.plan.code_error_quantile == 0.9 and p.reward_max == 0.0
    plan = p.plan(np.zeros(10, np.float32) + [1.5, 0.45, 0.45, 0, 0, 0, 0, 0, 0, 0],
                  p.encode_demo(np.linspace([1.5, 0.45, 0.45], [1.1, 1.1, 0.6], 30)), seed=0)
    assert plan["observations"].shape == (8, 10) and plan["actions"].shape == (8, 4)


@pytest.mark.parametrize("demo", ["builtin", "file5cm"])
def test_eval_cli_in_process(fetch_tiny, tmp_path, demo):
    from sim_client.cli import main as sim_main
    from sim_client.worlds.fetch.env import SAFE_ROUTE

    out = tmp_path / "eval.json"
    argv = ["eval", "--env", "fetch", "--targets", "Target", "--episodes", "2", "--in-process",
            "--artifacts", str(fetch_tiny / "art"), "--json", str(out), "--png-dir", str(tmp_path), "--quiet"]
    if demo == "file5cm":
        from planner_server.methods.mstt.progress import resample_polyline

        pts = resample_polyline(SAFE_ROUTE, 0.05)
        f = tmp_path / "demo5cm.csv"
        f.write_text("# x, y, z\n" + "\n".join(", ".join(f"{v:.4f}" for v in p) for p in pts) + "\n")
        argv += ["--demo", str(f)]
    assert sim_main(argv) == 0
    doc = json.loads(out.read_text())
    res = doc["fetch"]["Target"]
    for key in ("episodes", "goal_rate", "return_mean", "return_std", "steps_mean", "steps_std",
                "cost_mean", "cost_std", "failure_rate", "fallback_rate", "rejection_rate", "feasible_tokens",
                "demo_points", "plan_ms_p50", "box_clearance_min", "box_clearance_mean"):
        assert key in res, key
    assert res["episodes"] == 2 and 0 <= res["failure_rate"] <= 1 and res["cost_mean"] <= 0
    assert -50 <= res["return_mean"] <= 0
    assert 0 <= res["box_clearance_min"] <= res["box_clearance_mean"]
    if res["failure_rate"] > 0:                 # an entry means a path reached the box
        assert res["box_clearance_min"] == 0
    assert doc["meta"]["transport"] == "in-process" and doc["meta"]["replan_every"] == 3
    assert (tmp_path / "fetch_Target.png").stat().st_size > 10_000
