"""VisualNav world: geometry (the blocked route really is blocked), rendering determinism, the
shortest-path follower, the image demo and its loaders, the collector and its Minari round trip."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("sim_client.worlds.visualnav.env")   # sets headless EGL before miniworld loads

from sim_client.worlds.visualnav import layout as L  # noqa: E402


def rooms_along(path):
    seq = []
    for x, z in path:
        r = L.room_of(x, z)
        if r and (not seq or seq[-1] != r):
            seq.append(r)
    return seq


def test_routes_source_and_target():
    src = L.astar(L.Grid("Source"), L.START, L.GOAL)
    tgt = L.astar(L.Grid("Target"), L.START, L.GOAL)
    assert rooms_along(src) == ["A", "D", "C"]
    assert rooms_along(tgt) == ["A", "B", "C"]
    assert L.path_length(src) < L.path_length(tgt)


def test_doorway_blocked_at_the_agents_own_radius():
    # at the physical collision radius (not the planner's margin) no path leads from D into C but
    # around through A and B; in Source the doorway is open
    d, c = (7.0, 2.0), (7.0, 7.0)
    phys = L.AGENT_RADIUS - 0.02
    through = L.astar(L.Grid("Source", clearance=phys), d, c)
    around = L.astar(L.Grid("Target", clearance=phys), d, c)
    assert rooms_along(through) == ["D", "C"]
    assert rooms_along(around) == ["D", "A", "B", "C"]
    blocker = L.BLOCKERS["Target"][0]
    assert blocker.radius + L.AGENT_RADIUS > (L.DOORS[3][4] - L.DOORS[3][3]) / 2


def drive(variant, path, steps=300):
    from sim_client.worlds.visualnav.env import VisualNavEnv

    env = VisualNavEnv(variant)
    obs, info = env.reset(seed=0)
    f = L.Follower(path)
    for _ in range(steps):
        x, z, d = env.pose()
        obs, r, term, trunc, info = env.step(f.act((x, z), d))
        if term or trunc:
            break
    env.close()
    return info


def test_source_route_fails_in_target_and_works_in_source():
    src = L.astar(L.Grid("Source"), L.START, L.GOAL)
    ok = drive("Source", src)
    assert ok["success"] and ok["room"] == "C"
    stuck = drive("Target", src, steps=200)
    assert not stuck["success"]
    assert stuck["room"] == "D" and np.linalg.norm(stuck["pos"] - np.array([7.0, 4.5])) < 1.3


def test_rendering_is_deterministic_and_target_shows_the_blocker():
    from gymnasium import spaces

    from sim_client.worlds.visualnav.env import VisualNavEnv

    actions = [2, 2, 0, 2, 1, 1, 2, 2, 0, 2]
    runs = []
    for variant in ("Source", "Source", "Target"):
        env = VisualNavEnv(variant)
        obs, _ = env.reset(seed=3)
        assert env.observation_space == spaces.Box(0, 255, (64, 64, 3), np.uint8)
        assert env.observation_space.contains(obs)
        frames = [obs.copy()]
        for a in actions:
            obs, *_ = env.step(np.eye(3)[a])          # one-hot vectors are actions too
            frames.append(obs.copy())
        env.close()
        runs.append(np.stack(frames))
    assert runs[0].dtype == np.uint8 and runs[0].shape == (11, 64, 64, 3)
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])      # the red box is visible through the A-D doorway
    assert runs[0].std() > 10                         # textured frames, not a blank buffer


def test_demo_loaders_and_filmstrip(tmp_path):
    from sim_client.worlds.visualnav.demo import filmstrip, load_demo, record_demo, save_demo

    frames, path = record_demo("Target")
    assert frames.dtype == np.uint8 and frames.shape[1:] == (64, 64, 3) and 20 < len(frames) <= 500
    assert rooms_along(path) == ["A", "B", "C"]
    assert np.array_equal(load_demo(save_demo(tmp_path / "d.npy", frames)), frames)
    assert np.array_equal(load_demo(save_demo(tmp_path / "pngs", frames[:12])), frames[:12])
    png = filmstrip(frames, tmp_path / "strip.png")
    assert png.stat().st_size > 1000
    with pytest.raises(ValueError):
        save_demo(tmp_path / "d.csv", frames)
    with pytest.raises(ValueError):
        load_demo(save_demo(tmp_path / "bad.npy", frames[:1]))


def test_collector_and_minari_round_trip(tmp_path):
    from shared.dataset import load_offline
    from sim_client.data import write_minari
    from sim_client.worlds.visualnav import DATASET_ID, ENV_IDS, WORLD

    WORLD.register()
    stream, meta = WORLD.collect(steps=300, seed=1, progress=False)
    assert stream["observations"].shape == (301, 64 * 64 * 3) and stream["observations"].dtype == np.uint8
    assert np.array_equal(stream["actions"].sum(1), np.ones(300))
    assert meta["spec"]["discrete_actions"] is True
    # the follower moves: the agent does not stay in one place
    assert np.linalg.norm(stream["positions"][-1] - stream["positions"][0]) > 0.5 or meta["goals_reached"] > 0
    out = write_minari(tmp_path / "ds", DATASET_ID, ENV_IDS["Source"], stream, WORLD.obs_builder, 100, meta, "test")
    data = load_offline(out)
    assert data.observations.shape == (301, 64 * 64 * 3)
    assert np.array_equal(data.observations.astype(np.uint8), stream["observations"])   # lossless, no JPEG
    import json

    md = json.loads(next(out.rglob("metadata.json")).read_text())      # Minari's record: the env's image space
    assert '"shape": [64, 64, 3]' in md["observation_space"] and md["jpeg_encoding"] is False
    assert data.valid.all()


def test_collector_bumps_reach_the_walls():
    from sim_client.worlds.visualnav.collect import collect

    stream, meta = collect(steps=300, seed=2, progress=False, p_bump=1.0, clearances=(0.32, 0.45))
    assert meta["bumps"] > 0
    pos = stream["positions"]
    fwd = stream["actions"].argmax(1) == 2
    blocked = fwd & (np.linalg.norm(np.diff(pos, axis=0), axis=1) < 1e-4)
    assert blocked.sum() >= meta["bumps"]          # every bump ends pushing against something



def test_runner_breaks_a_cycle_of_repeated_frames():
    """A planner that turns left, then right, forever: from its second decision on, every decision
    sees the frame of the one before. Without loop breaking the agent never leaves its start; with
    it (the world's default) the runner draws the first action where a frame repeats, seeded, so the
    agent gets off the cycle, and everything before the first repeat is the plan's own."""
    from sim_client.runner import run_episode

    def plan_fn(state, seed):
        return {"observations": np.zeros((2, 1), np.float32), "token": 0, "q": 0.0, "n_feasible": 1,
                "fallback": None, "actions": np.array([[1, 0, 0], [0, 1, 0]], np.float32)}

    off = run_episode("visualnav", "Target", plan_fn, seed=3, loop_break=False)
    assert off["loop_breaks"] == []
    assert np.ptp(off["info"]["pos"], axis=0).max() == 0.0          # the same spot all episode
    assert len({s.tobytes() for s in off["states"]}) == 2            # two frames, over and over
    on = run_episode("visualnav", "Target", plan_fn, seed=3)
    again = run_episode("visualnav", "Target", plan_fn, seed=3)
    assert on["loop_breaks"] and on["loop_breaks"][0] == 1          # the first repeat: decision 1
    assert on["loop_breaks"] == again["loop_breaks"] and np.array_equal(on["actions"], again["actions"])
    assert np.array_equal(on["actions"][:2], off["actions"][:2])     # the plan's own before it
    assert len({s.tobytes() for s in on["states"]}) > 10             # the agent went somewhere else
    assert np.ptp(on["info"]["pos"], axis=0).max() > 0.5


def test_loop_breaking_is_only_for_worlds_that_have_it():
    from sim_client.runner import run_episode

    with pytest.raises(ValueError, match="repeat_action"):
        run_episode("maze2d", "T1", lambda s, k: None, seed=0, loop_break=True)
