"""The baselines (bc, bc_ta, diffuser, diffuser_t, dara): tiny training through mstt-train, the
planner contract, one episode through the runner, one Zenoh round trip, artifact checks."""
from __future__ import annotations

import json
import uuid

import numpy as np
import pytest

from planner_server import artifacts as art
from planner_server.methods import artifact_method, get_method, load_planner
from planner_server.train_cli import main as train_main
from sim_client.worlds import get_world
from planner_server.methods.base import DemoContext

SPEC = get_world("maze2d").spec
OPEN = DemoContext(mask=np.ones(1, bool))       # a mask-free planner's context
METHODS = ("bc", "bc_ta", "diffuser", "diffuser_t", "dara")


@pytest.fixture(scope="module")
def expert_dir(tmp_path_factory):
    from sim_client.data import collect_expert_to_minari

    out = tmp_path_factory.mktemp("expert") / "T2"
    collect_expert_to_minari("maze2d", "T2", out, episodes=2, seed=0, progress=False)
    return out


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    from sim_client.demos import builtin_demo, save_demo

    return save_demo(tmp_path_factory.mktemp("demo") / "T2.csv", builtin_demo("maze2d", "T2"))


@pytest.fixture(scope="module")
def trained(maze_data_dir, expert_dir, demo_file, tmp_path_factory):
    root = tmp_path_factory.mktemp("baselines")
    base = ["--env", "maze2d", "--data", str(maze_data_dir), "--tiny", "--quiet"]
    extra = {"bc": [], "diffuser": ["--set", "diffuser.steps=4"],       # the world preset's steps apply over --tiny
             "bc_ta": ["--target-data", str(expert_dir), "--init", str(root / "bc")],
             "diffuser_t": ["--demo", str(demo_file), "--init", str(root / "diffuser"), "--target", "T2"],
             "dara": ["--target-data", str(expert_dir)]}
    for m in METHODS:
        assert train_main(["--method", m, "--out", str(root / m)] + base + extra[m]) == 0, m
    return root


def test_expert_data_reaches_the_goal_on_the_open_route(expert_dir):
    from shared.dataset import load_offline

    d = load_offline(expert_dir)
    assert d.meta["variant"] == "T2" and d.meta["episodes"] == 2 and d.n_steps >= 2 * SPEC.episode_len
    assert d.meta["dataset_id"] == "mstt/maze2d-t2-expert-v0"
    assert (~d.valid).sum() == 1                       # the boundary between the two episodes
    pos = d.observations[:, :2]
    assert np.linalg.norm(pos[-1] - np.asarray(SPEC.goal)) < SPEC.goal_radius
    assert np.any(np.linalg.norm(pos - [3.0, 2.5], axis=1) < 0.3)        # route B, the one T2 leaves open


@pytest.mark.parametrize("method", METHODS)
def test_artifacts_load_and_answer_the_planner_contract(trained, method):
    path = trained / method
    cfg = json.loads((path / "config.json").read_text())
    assert cfg["method"] == method and artifact_method(path) == method
    assert not list(path.glob("*.pt")) and not list(path.glob("*.pkl"))
    p = load_planner(path)
    info = p.info().to_dict()
    assert info["method"] == method and info["needs_mask"] is False and info["codebook_size"] == 1
    assert info["manifest_hash"] == art.manifest_hash(path)
    ctx = p.encode_demo(np.zeros((5, 2)))
    assert ctx.mask.shape == (1,) and ctx.mask.all()
    with pytest.raises(ValueError):
        p.encode_demo(np.zeros((5, 3)))
    states = np.array([[1.0, 1.0, 0.0, 0.0], [3.0, 1.0, 0.5, -0.2]], np.float32)
    outs = p.plan_batch(states, [ctx, ctx], seeds=[1, 2])
    H = info["horizon"]
    for s, o in zip(states, outs):
        assert o["observations"].shape == (H, 4) and o["actions"].shape == (H, 2)
        assert np.isfinite(o["actions"]).all() and np.abs(o["actions"]).max() <= 1.0
        assert np.allclose(o["observations"][0], s)
    again = p.plan(states[0], ctx, seed=1)
    assert np.allclose(again["actions"], outs[0]["actions"], atol=1e-5)     # seeded: the same plan


def test_tampered_weights_are_refused(trained, tmp_path):
    import shutil

    dst = tmp_path / "bc"
    shutil.copytree(trained / "bc", dst)
    f = dst / "policy.safetensors"
    b = bytearray(f.read_bytes())
    b[-1] ^= 1
    f.write_bytes(bytes(b))
    with pytest.raises(art.ArtifactError, match="corrupt"):
        load_planner(dst)


def test_method_mismatch_and_missing_target_data_are_clear_errors(trained, maze_data_dir, tmp_path, capsys):
    with pytest.raises(art.ArtifactError, match="method"):
        get_method("bc_ta").load(trained / "bc")
    rc = train_main(["--method", "dara", "--env", "maze2d", "--data", str(maze_data_dir), "--out",
                     str(tmp_path / "x"), "--tiny", "--quiet"])
    assert rc == 2 and "--target-data" in capsys.readouterr().err
    rc = train_main(["--method", "bc", "--env", "maze2d", "--data", str(maze_data_dir), "--out",
                     str(tmp_path / "y"), "--tiny", "--quiet", "--set", "bc.nonsense=1"])
    assert rc == 2 and "unknown bc config field" in capsys.readouterr().err


def test_bc_ta_starts_from_bc_and_moves(trained):
    from safetensors.torch import load_file

    a = load_file(str(trained / "bc" / "policy.safetensors"))
    b = load_file(str(trained / "bc_ta" / "policy.safetensors"))
    assert a.keys() == b.keys()
    assert any(not np.allclose(a[k].numpy(), b[k].numpy()) for k in a if k.startswith("model."))
    assert json.loads((trained / "bc_ta" / "manifest.json").read_text())["target"] == "T2"


@pytest.mark.parametrize("method", ["bc", "diffuser_t"])
def test_one_episode_through_the_runner(trained, method):
    from sim_client.evaluate import evaluate
    from sim_client.planners import InProcess

    planner = InProcess(str(trained / method), "maze2d")
    info = planner.info()
    res = evaluate("maze2d", ["T2"], 1, planner, execution=info["execution"], replan_every=info["replan_every"],
                   tracking=info.get("tracking"), progress=False)
    assert res["T2"]["episodes"] == 1 and res["T2"]["steps_mean"] <= SPEC.episode_len
    assert res["T2"]["decisions"] == -(-SPEC.episode_len // info["horizon"])   # one plan per horizon


def test_zenoh_round_trip_matches_in_process(trained, serve, prefix):
    from sim_client.remote import RemotePlanner

    planners = [load_planner(trained / "diffuser"), load_planner(trained / "bc")]
    # one service per method, side by side under distinct key expressions
    eps = [serve([p], key_prefix=f"{prefix}/{p.method}")[0] for p in planners]
    demo = np.linspace([1.0, 1.0], [3.0, 1.0], 10)          # shorter than the plans: mask-free planners accept it
    state = np.array([1.1, 0.9, 0.0, 0.0], np.float32)
    for p, ep in zip(planners, eps):
        rp = RemotePlanner("maze2d", connect=[ep], prefix=f"{prefix}/{p.method}", timeout_s=5.0, wait_s=5.0)
        try:
            info = rp.info()
            assert info["method"] == p.method and info["needs_mask"] is False
            mask_id, feasible = rp.infer_mask(demo)
            assert feasible == [0]
            out = rp.plan(state, mask_id=mask_id, seed=5)
            ref = p.plan(state, p.encode_demo(demo), seed=5)
            assert np.allclose(out["observations"], ref["observations"])
            assert np.allclose(out["actions"], ref["actions"])
        finally:
            rp.close()


def test_one_planner_server_serves_two_methods_side_by_side(trained):
    """The real ``planner-server`` with ``--method-prefixes``: bc and diffuser_t of one env, each
    under PREFIX/<method>, reached by RemotePlanner as any planner is."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    from shared.zenoh_config import free_port
    from sim_client.remote import RemotePlanner

    root = Path(__file__).resolve().parents[1]
    ep = f"tcp/127.0.0.1:{free_port()}"
    prefix = f"t{uuid.uuid4().hex[:8]}"
    proc = subprocess.Popen([sys.executable, "-m", "planner_server.cli", "--artifacts", str(trained / "bc"),
                             "--artifacts", str(trained / "diffuser_t"), "--method-prefixes", "--prefix", prefix,
                             "--listen", ep, "--log-level", "WARNING"], cwd=root,
                            env=dict(os.environ, PYTHONPATH=str(root)), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    try:
        state = np.array([1.0, 1.1, 0.0, 0.0], np.float32)
        for method in ("bc", "diffuser_t"):
            rp = RemotePlanner("maze2d", connect=[ep], prefix=f"{prefix}/{method}", timeout_s=10.0, wait_s=30.0)
            try:
                assert rp.info()["method"] == method
                mask_id, _ = rp.infer_mask(np.linspace([1.0, 1.0], [1.0, 2.0], 5))
                out = rp.plan(state, mask_id=mask_id, seed=3)
                ref = load_planner(trained / method).plan(state, OPEN, seed=3)
                assert np.allclose(out["actions"], ref["actions"], atol=1e-5)
            finally:
                rp.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def test_fetch_diffuser_and_diffuser_t(tmp_path):
    """Diffuser on FetchReach: the world's preset (3-D tracker gains, grip velocity dims, horizon)
    reaches the artifact; start and goal are inpainted in 3-D; Diffuser_t fine-tunes on the
    position-only demo; one tracked episode reports the box's cost."""
    from sim_client.data import collect_to_minari
    from sim_client.demos import builtin_demo, save_demo
    from sim_client.evaluate import evaluate
    from sim_client.planners import InProcess

    fetch = get_world("fetch")
    collect_to_minari("fetch", tmp_path / "data", steps=600, seed=0, progress=False)
    demo = save_demo(tmp_path / "demo.csv", builtin_demo("fetch", "Target"))
    base = ["--env", "fetch", "--data", str(tmp_path / "data"), "--tiny", "--quiet", "--set", "diffuser.horizon=8",
            "--set", "diffuser.steps=4"]       # the world preset's sizes apply over --tiny: set them back
    assert train_main(["--method", "diffuser", "--out", str(tmp_path / "d")] + base) == 0
    assert train_main(["--method", "diffuser_t", "--out", str(tmp_path / "dt"), "--init", str(tmp_path / "d"),
                       "--demo", str(demo), "--target", "Target"] + base) == 0
    preset = fetch.train_presets["diffuser"]
    for m in ("d", "dt"):
        p = load_planner(tmp_path / m)
        info = p.info().to_dict()
        assert info["tracking"] == json.loads(preset["diffuser.tracking"]) and info["diffusion_horizon"] == 8
        s = np.r_[1.5, 0.45, 0.45, np.zeros(7)].astype(np.float32)
        out = p.plan(s, OPEN, seed=0)
        assert out["observations"].shape == (fetch.spec.episode_len, 10) and out["actions"].shape == (50, 4)
        assert np.allclose(out["observations"][0], s)
        assert np.allclose(out["observations"][7, :3], fetch.spec.goal, atol=1e-4)     # the goal, inpainted
        assert np.allclose(out["observations"][7:, 5:8], 0.0, atol=1e-4)              # at rest there
    cfg = json.loads((tmp_path / "dt" / "config.json").read_text())["diffuser"]
    assert cfg["velocity_dims"] == [5, 6, 7]
    stats = json.loads((tmp_path / "dt" / "train_stats.json").read_text())
    assert 0.3 < stats["velocity_scale"] < 2.0           # grip velocity per step vs position differences
    planner = InProcess(str(tmp_path / "dt"), "fetch")
    info = planner.info()
    res = evaluate("fetch", ["Target"], 1, planner, execution=info["execution"], replan_every=info["replan_every"],
                   tracking=info.get("tracking"), progress=False)
    assert res["Target"]["episodes"] == 1 and "failure_rate" in res["Target"] and "cost_mean" in res["Target"]


def test_eval_methods_all_is_the_papers_table(trained, tmp_path, capsys):
    """``sim-client eval --methods all`` compares the methods of the world's paper table (not every
    registered method), each found under ROOT/<env>/<method> (MSTT: the embedded artifacts)."""
    from sim_client.cli import main

    root = tmp_path / "root" / "maze2d"
    root.mkdir(parents=True)
    for m in METHODS:
        (root / m).symlink_to(trained / m)
    out = tmp_path / "t.json"
    rc = main(["eval", "--env", "maze2d", "--in-process", "--methods", "all", "--artifacts-root", str(tmp_path / "root"),
               "--targets", "T2", "--episodes", "1", "--png-dir", "", "--json", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().out
    res = json.loads(out.read_text())
    assert sorted(res["maze2d"]) == sorted(get_world("maze2d").paper) and res["meta"]["missing"] == []
    assert "(93%)" in capsys.readouterr().out          # the paper's figure beside a cell (BC_ta, DARA on T2)


def test_eval_methods_with_workers_is_the_same_table(trained, tmp_path):
    """``eval --methods ... --workers 2`` runs each method's episodes in worker processes: the same rows."""
    from sim_client.cli import main

    root = tmp_path / "root" / "maze2d"
    root.mkdir(parents=True)
    (root / "bc").symlink_to(trained / "bc")
    res = []
    for w in ("1", "2"):
        out = tmp_path / f"w{w}.json"
        assert main(["eval", "--env", "maze2d", "--in-process", "--methods", "bc", "--artifacts-root",
                     str(tmp_path / "root"), "--targets", "T1", "--episodes", "2", "--png-dir", "", "--json", str(out),
                     "--quiet", "--workers", w]) == 0
        row = json.loads(out.read_text())["maze2d"]["bc"]["T1"]
        res.append({k: v for k, v in row.items() if "_ms" not in k})       # timings differ
    assert res[0] == res[1] and res[0]["episodes"] == 2 and "return_mean" in res[0]


@pytest.mark.parametrize("method,section", [("diffuser", "diffuser"), ("dara", "dara")])
def test_training_speed_fields_are_checked(maze_data_dir, expert_dir, tmp_path, capsys, method, section):
    """``train_dtype`` must be float32, bfloat16 or auto; ``diffuser.lr_schedule`` constant or cosine."""
    base = ["--method", method, "--env", "maze2d", "--data", str(maze_data_dir), "--tiny", "--quiet",
            "--out", str(tmp_path / "x")] + (["--target-data", str(expert_dir)] if method == "dara" else [])
    assert train_main(base + ["--set", f"{section}.train_dtype=float16"]) == 2
    assert f"{section}.train_dtype must be float32, bfloat16 or auto, got 'float16'" in capsys.readouterr().err
    if method == "diffuser":
        assert train_main(base + ["--set", "diffuser.lr_schedule=linear"]) == 2
        assert "diffuser.lr_schedule must be one of constant, cosine" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("method", ["diffuser", "dara"])
def test_bfloat16_training_runs_and_float32_is_unchanged(maze_data_dir, expert_dir, tmp_path, method):
    """The bfloat16 autocast step (with fused Adam; Diffuser also with the cosine schedule) trains to a
    finite loss and float32 weights, and differs from the float32 run; float32 with the plain Adam
    is deterministic (the path every earlier artifact was trained on)."""
    from safetensors.numpy import load_file

    base = ["--method", method, "--env", "maze2d", "--data", str(maze_data_dir), "--tiny", "--quiet",
            "--set", f"{method}.steps=6"] + (["--target-data", str(expert_dir)] if method == "dara" else [])
    if method == "diffuser":
        base += ["--set", "diffuser.horizon=16", "--set", "diffuser.stride=2", "--set", "diffuser.ema_start=0"]
    fast = ["--set", f"{method}.train_dtype=bfloat16", "--set", f"{method}.fused_adam=true"]
    if method == "diffuser":
        fast += ["--set", "diffuser.lr_schedule=cosine"]
    for name, extra in (("a", []), ("b", []), ("bf", fast)):
        assert train_main(base + extra + ["--out", str(tmp_path / name)]) == 0
    comp = "diffuser" if method == "diffuser" else "policy"
    w = {n: load_file(str(tmp_path / n / f"{comp}.safetensors")) for n in ("a", "b", "bf")}
    assert all(np.array_equal(w["a"][k], w["b"][k]) for k in w["a"])
    assert all(v.dtype == np.float32 and np.isfinite(v).all() for v in w["bf"].values())
    assert any(not np.array_equal(w["a"][k], w["bf"][k]) for k in w["a"] if "norm" not in k)
    stats = json.loads((tmp_path / "bf" / "train_stats.json").read_text())
    loss = stats["final_loss"] if method == "diffuser" else stats["final_q_loss"]
    assert np.isfinite(loss)
    cfg = json.loads((tmp_path / "bf" / "config.json").read_text())[method]
    assert cfg["train_dtype"] == "bfloat16" and cfg["fused_adam"] is True
    assert load_planner(tmp_path / "bf").plan(np.zeros(SPEC.state_dim, np.float32), OPEN, seed=0)
