"""Demo progress in the decision (plan.progress_weight; methods/mstt/progress.py)."""
import numpy as np
import pytest
import torch

from planner_server.methods.mstt.config import ConfigError, preset
from planner_server.methods.mstt.planner import load_planner
from planner_server.methods.mstt.progress import demo_guide, progress_bonus, project
from sim_client.worlds import get_world
from sim_client.worlds.maze2d.demo import maze2d_demo

# an L: along +x for 1, then along +y for 1
L_PATH = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])


def test_project_arc_length_and_distance():
    pts = torch.tensor([[0.5, 0.2], [1.3, 0.5], [2.0, 2.0], [-1.0, 0.0]])
    s, off = project(pts, L_PATH)
    assert torch.allclose(s, torch.tensor([0.5, 1.5, 2.0, 0.0]), atol=1e-6)
    assert torch.allclose(off, torch.tensor([0.2, 0.3, float(np.hypot(1.0, 1.0)), 1.0]), atol=1e-6)


def test_project_window_keeps_points_on_the_reachable_stretch():
    # a U whose two legs pass 0.2 apart: a point beside the far leg, seen from the start of the
    # near leg, belongs to the near leg when the window does not reach the far one
    u = torch.tensor([[0.0, 0.0], [2.0, 0.0], [2.0, 0.2], [0.0, 0.2]])
    p = torch.tensor([[0.5, 0.15]])
    s_free, _ = project(p, u)
    assert s_free.item() == pytest.approx(2.0 + 0.2 + 1.5, abs=1e-5)          # the far leg is nearer
    s_win, off_win = project(p, u, s0=torch.tensor([0.4]), reach=1.0)
    assert s_win.item() == pytest.approx(0.5, abs=1e-5) and off_win.item() == pytest.approx(0.15, abs=1e-5)
    # the window clamps along a segment: the nearest point within reach of s0 = 0
    s_c, _ = project(torch.tensor([[1.8, 0.0]]), u, s0=torch.tensor([0.0]), reach=0.5)
    assert s_c.item() == pytest.approx(0.5, abs=1e-5)


def test_progress_bonus_prefers_forward_and_on_the_demo():
    state = torch.tensor([0.5, 0.0])
    ends = torch.tensor([[0.8, 0.0], [0.2, 0.0], [0.5, 0.3], [0.5, 0.0]])
    b = progress_bonus(state, ends, L_PATH, max_step=0.1, reach=10.0, off_weight=1.0)
    assert torch.allclose(b, torch.tensor([3.0, -3.0, -3.0, 0.0]), atol=1e-5)
    assert int(b.argmax()) == 0
    # at the demo's end arc length saturates and staying at the end point scores best
    at_end = torch.tensor([1.0, 1.0])
    b_end = progress_bonus(at_end, torch.tensor([[1.0, 1.0], [1.0, 1.2], [1.0, 0.8]]), L_PATH, 0.1, 10.0, 1.0)
    assert int(b_end.argmax()) == 0 and b_end[0].item() == pytest.approx(0.0, abs=1e-5)


def test_scripted_progress_equals_the_python_function():
    """``progress_bonus`` runs as TorchScript: the same numbers as the plain function."""
    from planner_server.methods.mstt import progress as pg

    assert pg._bonus_scripted.scripted
    g = torch.from_numpy(demo_guide(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.2, 1.3]]), 0.05))
    gen = torch.Generator().manual_seed(0)
    ends = torch.rand(200, 2, generator=gen) * 1.4 - 0.2
    for state, tube in ((torch.tensor([0.5, 0.1]), 0.0), (torch.tensor([1.1, 0.6]), 0.1)):
        got = progress_bonus(state, ends, g, 0.05, 0.8, 0.5, tube)
        ref = pg._bonus(state, ends, *pg._geometry(g), 0.05, 0.8, 0.5, tube, pg.TUBE_STEPS)
        assert torch.equal(got, ref)
        assert torch.equal(progress_bonus(state, ends, pg.guide_geometry(g), 0.05, 0.8, 0.5, tube), ref)


def test_demo_guide_is_the_resampled_polyline():
    g = demo_guide(np.array([[0.0, 0.0], [1.0, 0.0]]), 0.25)
    assert g.dtype == np.float32 and g.shape == (5, 2) and np.allclose(g[-1], [1.0, 0.0])


def test_config_checks_the_weights():
    cfg = preset(get_world("maze2d").spec, size="tiny")
    d = cfg.to_dict()
    d["plan"]["progress_weight"] = -1.0
    with pytest.raises(ConfigError, match="progress_weight"):
        type(cfg).from_dict(d)


def test_planner_progress_ranks_only_feasible_candidates(tiny_artifacts):
    from planner_server.methods.base import DemoContext

    off = load_planner(tiny_artifacts, plan_overrides={"progress_weight": 0.0})
    on = load_planner(tiny_artifacts, plan_overrides={"progress_weight": 500.0, "progress_off_weight": 0.5})
    demo = maze2d_demo("T1")
    from planner_server.methods.mstt.planner import DemoData

    assert off.encode_demo(demo).data.guide is None      # the weight off: the context keeps no guide
    ctx = on.encode_demo(demo)
    guide = ctx.data.guide
    assert guide.ndim == 2 and guide.shape[1] == 2 and np.allclose(guide[0], demo[0], atol=1e-6)
    mask = ctx.mask
    # the same mask (and demo end, the goal of a goal-conditioned critic) without its guide
    bare = DemoContext(mask=mask, n_windows=ctx.n_windows, data=DemoData(end=ctx.data.end))
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    changed = 0
    for seed in range(6):
        a = off.plan(s, off.encode_demo(demo), seed=seed)
        b = on.plan(s, ctx, seed=seed)
        c = on.plan(s, bare, seed=seed)                      # no guide: Q alone, as with the weight off
        assert np.array_equal(a["observations"], c["observations"])
        if b["fallback"] is None:
            assert mask[b["token"]]                          # Algorithm 2: never a masked token silently
        assert b["n_feasible"] == a["n_feasible"]            # the same candidates, ranked differently
        changed += int(not np.array_equal(a["observations"], b["observations"]))
        # the chosen candidate has the best Q + progress among the feasible ones
        if b["fallback"] is None:
            g = torch.from_numpy(guide)
            idx = min(on.config.plan.replan_every, on.spec.horizon - 1)
            st = torch.from_numpy(s[:2])
            mine = progress_bonus(st, torch.from_numpy(b["observations"][idx:idx + 1, :2]), g, on.spec.max_step,
                                  1.5 * on.spec.horizon * on.spec.max_step, 0.5)[0] * 500.0 * (1 - on.spec.gamma) + b["q"]
            other = progress_bonus(st, torch.from_numpy(a["observations"][idx:idx + 1, :2]), g, on.spec.max_step,
                                   1.5 * on.spec.horizon * on.spec.max_step, 0.5)[0] * 500.0 * (1 - on.spec.gamma) + a["q"]
            if a["fallback"] is None:
                assert mine.item() >= other.item() - 1e-3
    assert changed > 0
    # batched rows with and without a guide
    rows = on.plan_batch(np.stack([s, s]), [ctx, bare], seeds=[3, 3])
    assert np.array_equal(rows[0]["observations"], on.plan(s, ctx, seed=3)["observations"])
    assert np.array_equal(rows[1]["observations"], off.plan(s, bare, seed=3)["observations"])
    with pytest.raises(ValueError, match="contexts"):
        on.plan_batch(np.stack([s, s]), [ctx], seeds=[1, 2])


def test_in_process_handle_carries_the_guide(tiny_artifacts):
    from planner_server.methods.base import DemoContext
    from sim_client.planners import InProcess

    ip = InProcess(str(tiny_artifacts), "maze2d", plan_overrides={"progress_weight": 200.0})
    demo = maze2d_demo("T2")
    handle, n = ip.mask(demo)
    assert isinstance(handle, DemoContext) and int(handle.mask.sum()) == n and handle.data.guide is not None
    s = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    out = ip.plan_fn(handle)(s, 4)
    ref = ip.planner.plan(s, ip.planner.encode_demo(demo), seed=4)
    assert np.array_equal(out["observations"], ref["observations"])
