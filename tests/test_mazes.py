"""Mazes from any map: the layout and its routes, the one BFS/waypoint controller, the named
layouts, the large maze's targets, and a user's map through the CLIs (collect -> train -> eval)."""
import json

import numpy as np
import pytest

from sim_client.worlds import get_world
from sim_client.worlds.maze.layout import MapError, MazeLayout, corners, parse_map

USER_MAP = """\
// a small maze: two ways round a block; target T closes the right-hand one
#######
#S....#
#.###.#
#.....#
#.#.#G#
#######
target T: 5,3
episode_len: 150
horizon: 16
"""


def test_parse_map_round_trip_and_routes():
    lay = parse_map(USER_MAP)
    assert (lay.n_rows, lay.n_cols) == (6, 7) and lay.starts == ((1, 4),) and lay.goal == (5, 1)
    assert lay.targets == {"T": ((5, 3),)} and lay.settings == {"episode_len": 150, "horizon": 16}
    assert parse_map(lay.to_text()) == lay
    assert MazeLayout.from_dict(json.loads(json.dumps(lay.to_dict()))) == lay
    # the Source route goes right along the top; T walls (5,3) off, so its route goes down the left
    assert corners(lay.route("Source")) == [(1, 4), (5, 4), (5, 1)]
    assert corners(lay.route("T")) == [(1, 4), (1, 2), (5, 2), (5, 1)]
    assert lay.route_length("T") == 7 and not lay.is_free((5, 3), "T") and lay.is_free((5, 3))
    assert set(lay.route_cells()["T"]) == {(1, 3), (1, 2), (2, 2), (3, 2), (4, 2)}


@pytest.mark.parametrize("text, message", [
    ("#####\n#S.G.\n#####\n", "border must be walls"),
    ("#####\n#S..#\n#####\n", "exactly one goal"),
    ("#####\n#..G#\n#####\n", "no start"),
    ("#####\n#S.G#\n#####\ntarget T: 2,1\n", "leaves no way"),
    ("#####\n#S.G#\n#####\ntarget T: 0,0\n", "not an open cell"),
    ("#####\n#S.G#\n#####\nspeed: 3\n", "unknown setting"),
    ("#####\n#S.G#\n#####\ntarget T: 2;1\n", "x,y pairs"),
    ("#####\n#S.G#\n#####\nhello there\n", "line 4"),
])
def test_bad_maps_are_one_line_errors(text, message):
    with pytest.raises(MapError, match=message):
        parse_map(text, "m.txt")


def test_three_path_maze_is_one_instance_with_the_hand_listed_routes():
    from sim_client.worlds.maze2d.env import ROUTE_CELLS, ROUTES

    w = get_world("maze2d")
    # the corners and "which corridor" cells that used to be listed by hand, now from the map
    assert ROUTES == {"A": ((1, 1), (1, 4), (4, 4)), "B": ((1, 1), (3, 1), (3, 4), (4, 4)),
                      "C": ((1, 1), (5, 1), (5, 4), (4, 4))}
    assert ROUTE_CELLS == {"A": ((1, 2), (1, 3)), "B": ((3, 2), (3, 3)), "C": ((5, 2), (5, 3))}
    assert w.floors == {"Source": 120, "T1": 120, "T2": 120, "T3": 160}
    assert w.spec.bounds_low == (0.5, 0.5) and w.spec.bounds_high == (5.5, 4.5) and w.spec.goal == (4.0, 4.0)


def test_named_layouts_are_gymnasium_robotics_maps():
    from gymnasium_robotics.envs.maze import maps

    from sim_client.worlds.maze import UMAZE
    from sim_client.worlds.maze.maps import named_layout

    assert [list(r) for r in UMAZE.grid] == maps.U_MAZE
    large = named_layout("large")
    assert [list(r) for r in large.grid] == maps.LARGE_MAZE
    assert large.goal == (9, 1) and large.starts == ((1, 7),)
    assert large.settings["episode_len"] == 800
    assert named_layout("medium").goal == (6, 1)                 # D4RL's G: row 6, col 6
    with pytest.raises(MapError, match="unknown maze layout"):
        named_layout("huge")


def large_with_targets():
    from sim_client.worlds.maze.maps import named_layout

    # T1 closes the middle way down (a long detour over the top), T3 the middle way across and the
    # lower-left corridor
    return named_layout("large", targets={"T1": [(6, 4)], "T3": [(7, 3), (2, 5)]})


@pytest.mark.parametrize("variant, start", [("T1", (10.0, 7.0)), ("T3", (4.2, 1.1)), ("Source", (1.0, 7.0))])
def test_route_driver_goes_from_any_open_start_to_the_goal(variant, start):
    """The controller the demos and the expert use drives from an arbitrary open position to the
    goal point through the variant's open cells, and never enters a blocked cell."""
    from sim_client.worlds.maze.controller import RouteDriver
    from sim_client.worlds.maze.env import MazeEnv
    from sim_client.worlds.maze.layout import cell_of

    LAYOUT = large_with_targets()
    env = MazeEnv(LAYOUT, variant)
    obs, _ = env.reset(seed=0, options={"start": start})
    drive = RouteDriver.to_goal(LAYOUT, variant, obs["achieved_goal"], LAYOUT.goal)
    cells = set()
    for _ in range(1500):
        o = obs["observation"]
        obs, r, *_ = env.step(drive(o[:2], o[2:]))
        cells.add(tuple(cell_of(obs["achieved_goal"])))
        if drive.done:
            break
    env.close()
    assert drive.done and r == 1.0
    assert not cells & set(LAYOUT.blocked(variant))


def test_data_controller_covers_the_large_maze():
    from sim_client.worlds.maze.collect import MazeCollectConfig, collect_maze
    from sim_client.worlds.maze.layout import cell_of
    from sim_client.worlds.maze.world import maze_spec

    LAYOUT = large_with_targets()
    spec = maze_spec(LAYOUT, "large-test")
    d = collect_maze(LAYOUT, spec, MazeCollectConfig(steps=6000, seed=1), progress=False)
    visited = {tuple(c) for c in cell_of(d["observations"][:, :2])}
    assert visited <= set(LAYOUT.free_cells())
    assert len(visited) >= 25                                     # 6k steps reach well over half of 46 cells
    again = collect_maze(LAYOUT, spec, MazeCollectConfig(steps=500, seed=1), progress=False)
    assert np.array_equal(again["observations"], d["observations"][:501])


@pytest.mark.slow
def test_user_map_collect_train_eval_through_the_clis(tmp_path, capsys):
    from planner_server.train_cli import main as train_main
    from sim_client.cli import main as sim_main
    from sim_client.worlds import unregister_world  # noqa: F401  (the registry is restored below)

    mp = tmp_path / "rooms.txt"
    mp.write_text(USER_MAP)
    data, art, res, demo = tmp_path / "data", tmp_path / "art", tmp_path / "eval.json", tmp_path / "demo.csv"
    try:
        assert sim_main(["collect", "--env", "maze", "--map", str(mp), "--steps", "3000", "--out", str(data),
                         "--workers", "2", "--quiet"]) == 0
        meta = json.loads((data / "mstt_dataset.json").read_text())
        assert meta["world"] == "maze" and meta["spec"]["horizon"] == 16 and meta["spec"]["episode_len"] == 150
        assert parse_map(meta["world_source"]) == parse_map(USER_MAP) and meta["n_steps"] == 3000
        assert sim_main(["show-data", "--data", str(data), "--out", str(tmp_path / "d.png")]) == 0
        assert sim_main(["demo", "--env", "maze", "--map", str(mp), "--target", "T", "--out", str(demo)]) == 0
        assert train_main(["--data", str(data), "--out", str(art), "--tiny", "--quiet"]) == 0
        capsys.readouterr()
        assert sim_main(["eval", "--env", "maze", "--map", str(mp), "--episodes", "2", "--in-process",
                         "--artifacts", str(art), "--json", str(res), "--png-dir", str(tmp_path), "--quiet"]) == 0
        assert "floor" in capsys.readouterr().out
        out = json.loads(res.read_text())["maze"]["T"]
        assert out["episodes"] == 2 and out["feasible_tokens"] > 0 and out["decisions"] > 0
        assert (tmp_path / "maze_T.png").is_file()
        assert sim_main(["eval", "--env", "maze2d", "--map", str(mp), "--episodes", "1", "--in-process"]) == 2
    finally:                                # the registry's maze back to its default map
        from sim_client.worlds import configure_world

        from sim_client.worlds.maze import UMAZE
        configure_world("maze", UMAZE.to_text())


def test_source_demo_is_the_route_in_the_source_world():
    from sim_client.demos import builtin_demo

    demo = builtin_demo("maze2d", "Source")
    assert np.linalg.norm(demo[-1] - np.array([4.0, 4.0])) < 0.2 and np.linalg.norm(demo[0] - [1.0, 1.0]) < 0.3
    with pytest.raises(ValueError, match="unknown target"):
        builtin_demo("maze2d", "T9")
