"""The large maze world (D4RL maze2d-large's map): its targets change the route, its Source demo
and the D4RL-normalized score, the route-knowing expert's table."""
import numpy as np
import pytest

from sim_client.worlds import get_world


def test_large_maze_targets_change_the_route():
    lay = get_world("maze2d_large")
    from sim_client.worlds.maze2d_large import LAYOUT

    src = LAYOUT.route("Source")
    assert LAYOUT.route_length("Source") == 14
    for t, moves in {"T1": 22, "T2": 14, "T3": 22}.items():
        assert LAYOUT.route_length(t) == moves
        assert LAYOUT.route(t) != src                            # every target changes the shortest route
    assert len({tuple(LAYOUT.route(t)) for t in LAYOUT.targets}) == 3
    assert lay.floors == {"Source": 280, "T1": 440, "T2": 280, "T3": 440} and lay.spec.episode_len == 800


def test_source_demo_and_the_in_domain_score():
    from sim_client.demos import builtin_demo

    demo = builtin_demo("maze2d_large", "Source")
    assert np.linalg.norm(demo[-1] - np.array([9.0, 1.0])) < 0.2 and np.linalg.norm(demo[0] - [1.0, 7.0]) < 0.3
    w = get_world("maze2d_large")
    m = w.metrics([{"return": 6.7}, {"return": 273.99}])
    assert m["d4rl_score_mean"] == pytest.approx(50.0) and m["d4rl_score_std"] == pytest.approx(50.0)




def test_large_grid_is_gymnasium_robotics_large_maze():
    from gymnasium_robotics.envs.maze import maps

    from sim_client.worlds.maze.maps import named_layout
    from sim_client.worlds.maze2d_large import LAYOUT

    assert [list(r) for r in LAYOUT.grid] == maps.LARGE_MAZE
    ref = named_layout("large")
    assert (LAYOUT.starts, LAYOUT.goal) == (ref.starts, ref.goal)


def test_expert_table_runs(capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "expert_table.py"
    spec = importlib.util.spec_from_file_location("expert_table", path)
    et = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(et)
    assert et.main(["--env", "maze2d_large", "--targets", "T2", "--episodes", "1", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "T2" in out and "100%" in out
