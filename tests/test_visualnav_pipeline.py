"""MSTT on pixels: a tiny collect -> train -> plan pipeline on VisualNav, the masked critic on a
hand-made option graph, and one plan over Zenoh with an image demo (uint8 on the wire)."""
from __future__ import annotations


import numpy as np
import pytest

pytest.importorskip("sim_client.worlds.visualnav.env")   # headless EGL before miniworld loads
pytest.importorskip("torch")

from planner_server.methods.mstt_visual.model import masked_values  # noqa: E402
from planner_server.methods.base import DemoContext


def test_masked_values_on_a_hand_made_graph():
    # options 0 -> 1 -> 2 (2 reaches the goal) and 0 -> 3 (a dead end); tokens = option ids
    succ = np.array([[1, 3], [2, 2], [2, 2], [3, 3]])
    tokens = np.arange(4)
    ret = np.array([0.0, 0.0, 1.0, 0.0])
    terminal = np.array([False, False, True, False])
    g = 0.9
    all_open = masked_values(succ, tokens, ret, terminal, np.ones(4, bool), g)
    assert np.allclose(all_open, [g * g, g, 1.0, 0.0])
    no_1 = masked_values(succ, tokens, ret, terminal, np.array([True, False, True, True]), g)
    assert np.allclose(no_1, [0.0, g, 1.0, 0.0])     # option 0 can no longer continue through 1
    cut = masked_values(np.array([[-1, 3], [2, -1], [2, 2], [3, 3]]), tokens, ret, terminal, np.ones(4, bool), g)
    assert np.allclose(cut, [0.0, g, 1.0, 0.0])      # -1: no successor in that slot (0 -> 1 dropped)


@pytest.fixture(scope="module")
def tiny_visual(tmp_path_factory):
    from planner_server.train_cli import main as train_main
    from shared.dataset import load_offline
    from shared.specs import WorldSpec
    from sim_client.cli import main as sim_main

    root = tmp_path_factory.mktemp("visualnav")
    data_dir = root / "data"
    assert sim_main(["collect", "--env", "visualnav", "--steps", "400", "--out", str(data_dir), "--quiet"]) == 0
    data = load_offline(data_dir)
    spec = WorldSpec.from_dict(data.meta["spec"])
    assert spec.name == "visualnav" and spec.obs_shape == (64, 64, 3) and len(data.rewards) == 400
    out = root / "art"
    assert train_main(["--method", "mstt_visual", "--data", str(data_dir), "--out", str(out), "--tiny", "--quiet",
                       "--set", "encoder.steps=20", "--set", "tokenizer.steps=40"]) == 0
    from planner_server.methods import get_method

    return get_method("mstt_visual").load(out), out


def test_planner_contract_on_pixels(tiny_visual):
    from sim_client.worlds.visualnav.demo import record_demo

    planner, _ = tiny_visual
    info = planner.info().to_dict()
    for k in ("env", "method", "needs_mask", "horizon", "state_dim", "action_dim", "skill_slice", "codebook_size",
              "manifest_hash", "execution", "replan_every"):
        assert k in info
    assert info["state_dim"] == 64 * 64 * 3 and info["action_dim"] == 3 and info["horizon"] == 8
    frames, _ = record_demo("Target")
    mask = planner.infer_mask(frames)
    assert mask.shape == (planner.codebook_size,) and 1 <= mask.sum() <= len(frames) - 7
    assert np.array_equal(mask, planner.infer_mask(frames.reshape(len(frames), -1)))   # both layouts
    states = frames[[0, 20, 40]].reshape(3, -1)
    outs = planner.plan_batch(states, [DemoContext(mask=mask)] * 3, seeds=[1, 2, 3])
    for s, seed, o in zip(states, [1, 2, 3], outs):
        assert o["observations"].shape == (8, info["option_obs_dim"]) and o["actions"].shape == (8, 3)
        assert np.array_equal(o["actions"].sum(1), np.ones(8))                 # one-hot rows
        assert o["fallback"] is not None or mask[o["token"]]                    # feasible unless reported
        again = planner.plan(s, DemoContext(mask=mask), seed=seed)
        assert again["token"] == o["token"] and np.array_equal(again["actions"], o["actions"])
    empty = planner.plan(states[0], DemoContext(mask=np.zeros(planner.codebook_size, bool)), seed=0)
    assert empty["fallback"] == "empty_mask"


def test_tiny_evaluation_through_the_generic_eval(tiny_visual, tmp_path):
    from sim_client.evaluate import evaluate
    from sim_client.planners import InProcess
    from sim_client.tables import format_table

    _, path = tiny_visual
    res = evaluate("visualnav", ["Target"], 2, InProcess(str(path), "visualnav"), replan_every=8,
                   png_dir=tmp_path, progress=False)
    r = res["Target"]
    assert r["episodes"] == 2 and 0.0 <= r["goal_rate"] <= 1.0 and r["path_cost_mean"] >= 0.0
    assert (tmp_path / "visualnav_Target.png").stat().st_size > 1000
    assert "Cost" in format_table("visualnav", res, method="mstt_visual")


def test_one_plan_over_zenoh_with_an_image_demo(tiny_visual, serve):
    from sim_client.remote import RemotePlanner
    from sim_client.worlds.visualnav.demo import record_demo

    planner, _ = tiny_visual
    frames, _ = record_demo("Target")
    flat = frames.reshape(len(frames), -1)
    ep, prefix = serve([planner])
    with RemotePlanner("visualnav", connect=ep, prefix=prefix, wait_s=10, history=False) as rp:
        assert rp.info()["option_obs_dim"] == planner.info().option_obs_dim
        mask_id, feasible = rp.infer_mask(flat)                    # uint8 frames on the wire
        local = planner.infer_mask(frames)
        assert sorted(feasible) == sorted(np.nonzero(local)[0].tolist())
        out = rp.plan(flat[10], mask_id=mask_id, seed=5)
        ref = planner.plan(flat[10], DemoContext(mask=local), seed=5)
        assert out["token"] == ref["token"] and np.array_equal(out["actions"], ref["actions"])
        long_demo = np.concatenate([flat] * (500 // len(flat) + 1))[:500]   # the server admits 500 frames
        mid, _ = rp.infer_mask(long_demo)
        assert isinstance(mid, str) and mid != mask_id


def test_id_baseline_follows_demo_frames(tiny_visual, tmp_path):
    from planner_server.methods import load_planner
    from planner_server.train_cli import main as train_main
    from sim_client.worlds.visualnav.demo import record_demo

    _, mstt_art = tiny_visual
    data_dir = mstt_art.parent / "data"
    out = tmp_path / "id"
    assert train_main(["--method", "id_visual", "--data", str(data_dir), "--out", str(out), "--tiny", "--quiet",
                       "--set", "encoder.steps=10"]) == 0
    planner = load_planner(out)
    assert planner.info().method == "id_visual" and planner.info().replan_every == 1
    frames, _ = record_demo("Target")
    ctx = planner.encode_demo(frames)
    m = ctx.mask
    assert m.sum() == 1 and len(ctx.data) == len(frames)          # the demo's latents travel in its context
    o = planner.plan(frames[5].reshape(-1), ctx)
    assert o["actions"].shape == (8, 3) and np.array_equal(o["actions"].sum(1), np.ones(8))
    assert 0 <= o["diagnostics"]["demo_index"] < len(frames)
    with pytest.raises(ValueError, match="give it the demo"):
        planner.plan(frames[5].reshape(-1), DemoContext(mask=m))
    # temperature > 0 samples the inverse model's softmax by the request seed (reproducible per seed)
    hot = load_planner(out, plan_overrides={"temperature": 5.0})
    hc = hot.encode_demo(frames)
    acts = [int(hot.plan(frames[5].reshape(-1), hc, seed=s)["actions"][0].argmax()) for s in range(30)]
    assert acts == [int(hot.plan(frames[5].reshape(-1), hc, seed=s)["actions"][0].argmax()) for s in range(30)]
    assert len(set(acts)) > 1
    with pytest.raises(ValueError, match="unknown plan setting"):
        load_planner(out, plan_overrides={"n_candidates": 3})


@pytest.fixture(scope="module")
def tiny_id(tiny_visual):
    from planner_server.methods import load_planner
    from planner_server.train_cli import main as train_main

    _, mstt_art = tiny_visual
    out = mstt_art.parent / "id"
    assert train_main(["--method", "id_visual", "--data", str(mstt_art.parent / "data"), "--out", str(out),
                       "--tiny", "--quiet", "--set", "encoder.steps=10"]) == 0
    return load_planner(out)


def test_fifty_demos_through_one_service_are_answered_each_from_its_own(tiny_id, serve):
    """The ID baseline keeps each demo's frames in its context: with 50 distinct demos in flight on
    one service, every plan follows its own demo (the service caches contexts by content hash)."""
    from sim_client.remote import RemotePlanner
    from sim_client.worlds.visualnav.demo import record_demo

    frames, _ = record_demo("Target")
    flat = frames.reshape(len(frames), -1)
    rng = np.random.default_rng(0)
    demos = []
    for k in range(50):                           # 50 distinct demos: other stretches, other pixels
        d = flat[k % (len(flat) - 12):][:12].copy()
        d[:, rng.integers(d.shape[1], size=64)] = rng.integers(0, 256, size=64, dtype=np.uint8)
        demos.append(d)
    state = flat[3]
    refs = [tiny_id.plan(state, tiny_id.encode_demo(d), seed=0) for d in demos]
    assert len({(r["token"], round(r["q"], 5)) for r in refs}) >= 25      # the demos do lead elsewhere
    ep, prefix = serve([tiny_id])
    with RemotePlanner("visualnav", connect=ep, prefix=prefix, wait_s=10, history=False) as rp:
        mids = [rp.infer_mask(d)[0] for d in demos]            # all 50 known to the service first
        assert len(set(mids)) == 50
        for mid, ref in zip(mids, refs):
            out = rp.plan(state, mask_id=mid, seed=0)
            assert out["token"] == ref["token"] and np.isclose(out["q"], ref["q"], atol=1e-5)
            assert np.allclose(out["observations"], ref["observations"], atol=1e-5)


def test_nearest_feasible_selection_and_unknown_select(tiny_visual):
    from planner_server.methods import get_method
    from sim_client.worlds.visualnav.demo import record_demo

    _, path = tiny_visual
    planner = get_method("mstt_visual").load(path, plan_overrides={"select": "nearest", "k_feasible": 3,
                                                                                "retrieval": "latent"})
    frames, _ = record_demo("Target")
    mask = planner.infer_mask(frames)
    o = planner.plan(frames[30].reshape(-1), DemoContext(mask=mask), seed=0)
    assert o["fallback"] is None and mask[o["token"]] and 1 <= o["n_feasible"] <= 3
    # the chosen option is the best of the 3 nearest feasible options
    z = planner.latents(frames[30][None])[0]
    dist = ((planner.z_start - z) ** 2).sum(1)
    feas = np.nonzero(mask[planner.tokens])[0]
    k3 = feas[np.argsort(dist[feas])[:3]]
    q = planner.values(mask)
    assert o["diagnostics"]["option_index"] in k3 and np.isclose(o["q"], q[k3].max())
    with pytest.raises(ValueError, match="plan.select"):
        get_method("mstt_visual").load(path, plan_overrides={"select": "best"})


def test_reach_keeps_the_choice_where_the_agent_is(tiny_visual):
    """plan.reach: only options starting within reach steps of driving of the nearest one compete; when
    none of them is admitted, the one of them with the best masked Q runs (reported), not an admitted
    option that starts across the map (whose actions mean nothing here)."""
    from planner_server.methods import get_method
    from sim_client.worlds.visualnav.demo import record_demo

    _, path = tiny_visual
    frames, _ = record_demo("Target")
    frame = frames[30].reshape(-1)
    chosen = {}
    for reach in (0.0, 1.0):
        planner = get_method("mstt_visual").load(path, plan_overrides={
            "select": "nearest", "k_feasible": 1, "retrieval": "latent", "reach": reach})
        z = planner.latents(frame[None])[0]
        dist = np.sqrt(((planner.z_start - z) ** 2).sum(1))
        order = np.argsort(dist, kind="stable")
        bound = dist[order[0]] + 1.0 * planner.step_scale
        near, far = order[dist[order] <= bound], order[dist[order] > bound]
        assert len(far) > 0
        # only the far option is admitted (token 0); a near one leads into admitted options (Q > 0)
        planner.tokens = np.ones_like(planner.tokens)
        planner.tokens[far[0]] = 0
        mask = np.zeros(planner.codebook_size, bool)
        mask[0] = True
        q = np.zeros(len(planner.starts))
        q[near[-1]], q[far[0]] = 0.5, 1.0
        planner.values = lambda m: q
        o = planner.plan(frame, DemoContext(mask=mask), seed=0)
        chosen[reach] = (o["diagnostics"]["option_index"], o["fallback"])
    assert chosen[0.0] == (far[0], None)                      # no bound: the admitted option, wherever it starts
    assert chosen[1.0] == (near[-1], "near_infeasible")       # bounded: the best valued option here
    with pytest.raises(ValueError, match="plan.reach"):
        get_method("mstt_visual").load(path, plan_overrides={"reach": -1.0})


def test_ranked_ties_and_pool_groups():
    from planner_server.methods.mstt_visual.model import coarser, pooled_frames, ranked
    from planner_server.methods.mstt_visual.planner import VisualPlanner

    d = np.array([3.0, 1.0, 2.0, 1.0, 2.0, 2.0, 0.5])
    assert ranked(d, "index").tolist() == [6, 1, 3, 2, 4, 5, 0]          # equal distances in dataset order
    orders = {tuple(ranked(d, "random", np.random.default_rng(s))) for s in range(20)}
    assert len(orders) > 1 and all(np.all(np.diff(d[list(o)]) >= 0) for o in orders)
    o = ranked(d, "index")
    assert VisualPlanner._with_ties(d, o, 2) == 3 and VisualPlanner._with_ties(d, o, 4) == 6
    assert VisualPlanner._with_ties(d, o, 1) == 1 and VisualPlanner._with_ties(d, o, 9) == 7
    # block sums are exact and a coarser raster of them equals pooling the frame coarser
    f = np.random.default_rng(0).integers(0, 256, (3, 64 * 64 * 3)).astype(np.uint8)
    p8 = pooled_frames(f, 8)
    assert p8.shape == (3, 192) and p8.dtype == np.int64 and p8.sum() == f.astype(np.int64).sum()
    assert np.array_equal(coarser(p8, 8, 4), pooled_frames(f, 4))


def _boundary_tie(planner, frame, rank_a=7):
    """Make the options ranked rank_a and rank_a + 1 for ``frame`` start on the same latent (an exact
    tie across the pool's edge); the second one gets the best Q."""
    z = planner.latents(frame[None])[0]
    order = np.argsort(((planner.z_start - z) ** 2).sum(1), kind="stable")
    i, j = int(order[rank_a]), int(order[rank_a + 1])
    planner.z_start = planner.z_start.copy()
    planner.z_start[j] = planner.z_start[i]
    q = np.full(len(planner.starts), 0.5)
    q[j] = 1.0
    planner.values = lambda mask: q
    return i, j


def test_a_tie_across_the_pool_edge_does_not_decide(tiny_visual):
    """Options that start on the same frame are as near as each other; with pool_ties they join the
    pool together, so the order a sort gives equal keys (CPU-dependent in numpy) decides nothing."""
    from planner_server.methods import get_method
    from sim_client.worlds.visualnav.demo import record_demo

    _, path = tiny_visual
    frames, _ = record_demo("Target")
    frame = frames[30].reshape(-1)
    ctx = DemoContext(mask=np.ones(get_method("mstt_visual").load(path).codebook_size, bool))
    # the pool of the 8 nearest (select = sampled: the edge between ranks 8 and 9) and the 4 nearest
    # feasible (select = nearest, every option feasible here: the edge between ranks 4 and 5)
    for plan, edge in (({"select": "sampled", "n_candidates": 8, "min_pool": 8}, 7),
                       ({"select": "nearest", "k_feasible": 4}, 3)):
        chosen = {}
        for pool_ties in (True, False):
            planner = get_method("mstt_visual").load(path, plan_overrides={
                **plan, "ties": "random", "pool_ties": pool_ties, "retrieval": "latent"})
            _, j = _boundary_tie(planner, frame, edge)
            chosen[pool_ties] = {planner.plan(frame, ctx, seed=s)["diagnostics"]["option_index"] for s in range(12)}
        assert chosen[True] == {j}               # every tie order: the tied option with the best Q competes
        assert len(chosen[False]) > 1 and j in chosen[False]     # the old pool: in or out by the sort's order
        planner = get_method("mstt_visual").load(path, plan_overrides={**plan, "ties": "index", "retrieval": "latent"})
        _, j = _boundary_tie(planner, frame, edge)
        assert {planner.plan(frame, ctx, seed=s)["diagnostics"]["option_index"] for s in range(4)} == {j}


def test_pixel_retrieval_is_exact_and_needs_the_frames(tiny_visual, tmp_path):
    import json
    import shutil
    from planner_server.methods import get_method
    from planner_server.methods.mstt_visual.model import pooled_frames
    from shared.dataset import load_offline

    planner, path = tiny_visual
    assert planner.pix is not None and planner.pix.shape == (len(planner.starts), 192)
    px = get_method("mstt_visual").load(path, plan_overrides={"retrieval": "pixels", "select": "nearest",
                                                               "k_feasible": 1})
    mask = np.ones(px.codebook_size, bool)
    data = load_offline(path.parent / "data")
    obs = np.asarray(data.observations).reshape(len(data.observations), -1)
    t = int(planner.starts[25])
    o = px.plan(obs[t], DemoContext(mask=mask), seed=0)
    d = ((pooled_frames(obs[planner.starts], 8) - pooled_frames(obs[t:t + 1], 8)) ** 2).sum(1)
    assert o["diagnostics"]["start_distance"] == 0.0 and d[o["diagnostics"]["option_index"]] == 0
    assert o["diagnostics"]["retrieval"] == "pixels"
    # artifacts from before the frames component: latent retrieval works, pixels says what is missing
    old = tmp_path / "old"
    shutil.copytree(path, old)
    (old / "frames.safetensors").unlink()
    man = json.loads((old / "manifest.json").read_text())
    del man["files"]["frames.safetensors"]
    (old / "manifest.json").write_text(json.dumps(man))
    assert planner.config.plan.retrieval == "pixels" and planner.info().extra["retrieval"] == "pixels"  # auto
    assert get_method("mstt_visual").load(old).pix is None
    assert get_method("mstt_visual").load(old).config.plan.retrieval == "latent"                       # auto
    with pytest.raises(ValueError, match="frames.safetensors"):
        get_method("mstt_visual").load(old, plan_overrides={"retrieval": "pixels"})
    with pytest.raises(ValueError, match="plan.ties"):
        get_method("mstt_visual").load(path, plan_overrides={"ties": "cpu"})
