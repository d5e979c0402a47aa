"""Diffuser and Diffuser_t on pixels (Table 3's rows): tiny training through mstt-train (with a trained
and a reused frame encoder), the planner contract with the demo's last frame as the goal, one
episode through the generic eval, the Table 3 comparison, one plan over Zenoh."""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("sim_client.worlds.visualnav.env")   # headless EGL before miniworld loads
pytest.importorskip("torch")

from planner_server import artifacts as art  # noqa: E402
from planner_server.methods import load_planner, method_names  # noqa: E402
from planner_server.train_cli import main as train_main  # noqa: E402
from planner_server.methods.base import DemoContext


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from sim_client.cli import main as sim_main
    from sim_client.worlds.visualnav.demo import record_demo, save_demo

    root = tmp_path_factory.mktemp("vn_diffuser")
    data = root / "data"
    assert sim_main(["collect", "--env", "visualnav", "--steps", "300", "--out", str(data), "--quiet"]) == 0
    frames, _ = record_demo("Target")
    demo = save_demo(root / "demo.npy", frames)
    arts = root / "art" / "visualnav"
    dv, dvt = arts / "diffuser_visual", arts / "diffuser_t_visual" / "Target"
    assert train_main(["--method", "diffuser_visual", "--data", str(data), "--out", str(dv), "--tiny", "--quiet"]) == 0
    assert train_main(["--method", "diffuser_t_visual", "--data", str(data), "--out", str(dvt), "--tiny", "--quiet",
                       "--init", str(dv), "--demo", str(demo), "--target", "Target"]) == 0
    return {"root": root, "data": data, "demo": demo, "frames": frames, "dv": dv, "dvt": dvt}


@pytest.mark.parametrize("which,method", [("dv", "diffuser_visual"), ("dvt", "diffuser_t_visual")])
def test_planner_contract_with_the_demo_goal(trained, which, method):
    path = trained[which]
    cfg = json.loads((path / "config.json").read_text())
    assert cfg["method"] == method and not list(path.glob("*.pt"))
    p = load_planner(path)
    info = p.info().to_dict()
    assert info["method"] == method and info["needs_mask"] is False and info["codebook_size"] == 1
    assert info["manifest_hash"] == art.manifest_hash(path) and info["option_obs_dim"] == 16
    H = info["horizon"]
    assert info["replan_every"] == H == cfg["diffuser"]["horizon"]           # open loop by default
    frames = trained["frames"]
    flat = frames.reshape(len(frames), -1)
    ctx = p.encode_demo(flat)
    mask = ctx.mask
    assert mask.shape == (1,) and mask.all()
    assert np.array_equal(p.encode_demo(frames).data, ctx.data)             # both layouts
    goal = ctx.data
    assert np.allclose(goal, p.latents(flat[-1:])[0])                       # the demo's last frame
    with pytest.raises(ValueError):
        p.infer_mask(np.zeros((5, 7), np.uint8))
    with pytest.raises(ValueError, match="demo's last frame"):
        p.plan(flat[0], DemoContext(mask=mask), seed=0)                     # no goal without the demo
    o = p.plan(flat[0], ctx, seed=3)
    assert o["observations"].shape == (H, 16) and o["actions"].shape == (H, 3)
    assert np.array_equal(o["actions"].sum(1), np.ones(H)) and set(np.unique(o["actions"])) <= {0.0, 1.0}
    again = p.plan(flat[0], ctx, seed=3)
    assert np.array_equal(again["actions"], o["actions"]) and np.allclose(again["observations"], o["observations"])
    other = p.plan(flat[0], DemoContext(mask=mask, data=goal + 3.0), seed=3)
    assert not np.allclose(other["observations"], o["observations"])        # the goal conditions the plan
    with pytest.raises(ValueError, match="unknown plan setting"):
        load_planner(path, plan_overrides={"n_candidates": 2})
    assert load_planner(path, plan_overrides={"replan_every": 2}).info().replan_every == 2
    inv = load_planner(path, plan_overrides={"actions": "inverse"})       # actions from the planned latents
    oi = inv.plan(flat[0], ctx, seed=3)
    assert np.allclose(oi["observations"], o["observations"]) and np.array_equal(oi["actions"].sum(1), np.ones(H))
    raw = oi["observations"] * inv.std + inv.mean
    import torch
    with torch.no_grad():
        want = inv.encoder.inverse(torch.as_tensor(np.concatenate([raw[:-1], raw[1:]], 1))).argmax(1).numpy()
    assert np.array_equal(oi["actions"][:-1].argmax(1), want)
    with pytest.raises(ValueError, match="plan.actions"):
        load_planner(path, plan_overrides={"actions": "tracker"})


def test_finetuning_moves_only_the_diffuser_and_records_the_demo(trained):
    enc_a = art.load_tensors(trained["dv"], "encoder")
    enc_b = art.load_tensors(trained["dvt"], "encoder")
    assert all(np.array_equal(enc_a[k].numpy(), enc_b[k].numpy()) for k in enc_a)
    da, db = art.load_tensors(trained["dv"], "diffuser"), art.load_tensors(trained["dvt"], "diffuser")
    assert any(not np.array_equal(da[k].numpy(), db[k].numpy()) for k in da if k.startswith("model."))
    mf = json.loads((trained["dvt"] / "manifest.json").read_text())
    assert mf["target"] == "Target" and mf["demo_sha256"] == art.sha256_file(trained["demo"])
    with pytest.raises(SystemExit):      # argparse: --demo is a flag of the method
        train_main(["--method", "diffuser_t_visual", "--data", str(trained["data"]), "--out", "x", "--demo"])
    assert train_main(["--method", "diffuser_t_visual", "--data", str(trained["data"]), "--out",
                       str(trained["root"] / "no_demo"), "--tiny", "--quiet", "--init", str(trained["dv"])]) == 2


def test_reused_encoder_is_the_given_one(trained):
    out = trained["root"] / "reused"
    assert train_main(["--method", "diffuser_visual", "--data", str(trained["data"]), "--out", str(out), "--tiny",
                       "--quiet", "--encoder", str(trained["dv"]), "--set", "diffuser.steps=2"]) == 0
    a, b = art.load_tensors(trained["dv"], "encoder"), art.load_tensors(out, "encoder")
    assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)
    stats = json.loads((out / "train_stats.json").read_text())
    assert stats["encoder"]["same_dataset"] is True and stats["encoder"]["seconds"] == 0.0
    assert train_main(["--method", "diffuser_visual", "--data", str(trained["data"]), "--out", str(out) + "x",
                       "--tiny", "--quiet", "--set", "critic.steps=2"]) == 2


def test_one_episode_and_the_table3_comparison(trained, tmp_path, capsys):
    from sim_client.cli import main as sim_main
    from sim_client.evaluate import evaluate
    from sim_client.planners import InProcess
    from sim_client.worlds import get_world

    res = evaluate("visualnav", ["Target"], 1, InProcess(str(trained["dv"]), "visualnav"), replan_every=8,
                   png_dir=None, progress=False)
    r = res["Target"]
    assert r["episodes"] == 1 and r["path_cost_mean"] >= 0.0 and r["decisions"] == int(np.ceil(r["steps_mean"] / 8))   # H-step plans, 8 steps each
    # --methods all for this world is Table 3's four rows
    assert [m for m in method_names() if m in get_world("visualnav").paper] == \
        ["mstt_visual", "id_visual", "diffuser_visual", "diffuser_t_visual"]
    rc = sim_main(["eval", "--env", "visualnav", "--in-process", "--methods", "diffuser_visual,diffuser_t_visual",
                   "--artifacts-root", str(trained["root"] / "art"), "--episodes", "1", "--png-dir", "", "--quiet",
                   "--json", str(tmp_path / "t3.json")])
    out = capsys.readouterr().out
    assert rc == 0 and "(10%)" in out and "(16%)" in out and "(2.4±3.7)" in out
    meta = json.loads((tmp_path / "t3.json").read_text())["meta"]["planners"]
    assert meta["diffuser_t_visual"]["Target"]["artifacts"].endswith("diffuser_t_visual/Target")


def test_one_plan_over_zenoh_with_the_image_demo(trained, serve):
    from sim_client.remote import RemotePlanner

    planner = load_planner(trained["dvt"])
    flat = trained["frames"].reshape(len(trained["frames"]), -1)
    ep, prefix = serve([planner])
    with RemotePlanner("visualnav", connect=ep, prefix=prefix, wait_s=10, history=False) as rp:
        info = rp.info()
        assert info["method"] == "diffuser_t_visual" and info["needs_mask"] is False
        mask_id, feasible = rp.infer_mask(flat)                # uint8 frames on the wire; the goal stays there
        assert list(feasible) == [0]
        out = rp.plan(flat[3], mask_id=mask_id, seed=7)
        ref = planner.plan(flat[3], planner.encode_demo(flat), seed=7)
        assert np.array_equal(out["actions"], ref["actions"])
        assert np.allclose(out["observations"], ref["observations"], atol=1e-5)
