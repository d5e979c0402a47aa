import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim_client.worlds  # noqa: F401  (registers the ids)
from sim_client.controllers import WaypointFollower
from sim_client.worlds.maze2d.env import OPEN_ROUTE, Maze2DEnv, maze_map, route_waypoints



def run_route(variant, route, seed=0):
    env = gym.make(f"mstt/Maze2D-{variant}-v0")
    obs, info = env.reset(seed=seed)
    follow = WaypointFollower(route_waypoints(route))
    first, total, steps = None, 0.0, 0
    while True:
        o = obs["observation"]
        obs, r, term, trunc, info = env.step(follow(o[:2], o[2:]))
        steps += 1
        total += r
        if info["success"] and first is None:
            first = steps
        assert not term
        if trunc:
            break
    env.close()
    return first, total, steps


def test_check_env():
    for v in ("Source", "T1"):
        check_env(gym.make(f"mstt/Maze2D-{v}-v0").unwrapped, skip_render_check=True)


def test_maps():
    m = maze_map("T1")
    assert m[3][3] == 1 and m[3][5] == 1 and m[3][1] == 0   # (3,2),(5,2) blocked; (1,2) open
    assert maze_map("Source")[3] == [1, 0, 1, 0, 1, 0, 1]
    with pytest.raises(ValueError, match="unknown Maze2D variant"):
        maze_map("T9")


def test_reset_and_observation_frame():
    env = gym.make("mstt/Maze2D-Source-v0")
    starts = []
    for seed in range(20):
        obs, info = env.reset(seed=seed)
        assert obs["observation"].shape == (4,)
        assert np.allclose(obs["desired_goal"], [4, 4])
        assert np.allclose(obs["observation"][2:], 0)
        starts.append(obs["achieved_goal"])
    starts = np.array(starts)
    assert np.all(np.abs(starts - 1.0) <= 0.25) and starts.std() > 0.05
    obs1, _ = env.reset(seed=3)
    obs2, _ = env.reset(seed=3)
    assert np.allclose(obs1["observation"], obs2["observation"])


def test_reward_radius_and_no_termination():
    env = Maze2DEnv("Source")
    env.reset(seed=0)
    env.set_state([4.0, 3.55])
    _, r, term, trunc, info = env.step([0.0, 0.0])
    assert r == 1.0 and info["success"] and not term
    env.set_state([4.0, 3.4])
    _, r, _, _, info = env.step([0.0, 0.0])
    assert r == 0.0 and not info["success"]


def test_truncated_at_350():
    _, _, steps = run_route("Source", "A")
    assert steps == 350


@pytest.mark.parametrize("target", ["T1", "T2", "T3"])
def test_targets_admit_only_their_route(target):
    for route in "ABC":
        first, total, _ = run_route(target, route)
        if route == OPEN_ROUTE[target]:
            assert first is not None and first <= 350 and total > 0
        else:
            assert first is None and total == 0


def test_source_admits_all_routes():
    for route in "ABC":
        first, _, _ = run_route("Source", route)
        assert first is not None


def test_building_the_env_leaves_no_xml_file_behind():
    """gymnasium-robotics writes each maze's XML into the temp folder and never removes it."""
    import tempfile
    from pathlib import Path

    from sim_client.worlds.maze2d.env import Maze2DEnv

    tmp = Path(tempfile.gettempdir())
    before = set(tmp.glob("ant_maze*.xml"))
    env = Maze2DEnv("T1")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.close()
    assert set(tmp.glob("ant_maze*.xml")) <= before
