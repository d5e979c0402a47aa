import json

import numpy as np
import pytest

from shared.dataset import DatasetError, load_offline
from sim_client.cli import main as sim_main
from sim_client.demos import DemoError, load_demo, polyline
from sim_client.worlds.maze2d.demo import maze2d_demo
from sim_client.worlds.maze2d.env import cell_of, free_cells


def test_dataset_round_trip(maze_data_dir):
    d = load_offline(maze_data_dir)
    assert d.observations.shape == (20_001, 4) and d.actions.shape == (20_000, 2)
    assert d.valid.all()
    assert d.meta["world"] == "maze2d" and d.meta["seed"] == 0
    assert d.meta["controller_settings"]["action_noise"] == 0.5
    # contiguous stream: each axis moves by about the physical max speed (5 units/s x 0.01 s) per step at most
    delta = np.abs(np.diff(d.observations[:, :2], axis=0))
    assert delta.max() <= 0.055  # velocity is clipped before each step; one step of acceleration on top
    assert 0.02 < np.median(np.linalg.norm(delta, axis=1)) < 0.06
    assert np.abs(d.actions).max() <= 1.0
    # never inside a wall cell
    free = {tuple(c) for c in free_cells("Source")}
    assert all(tuple(c) in free for c in cell_of(d.observations[::50, :2]))
    starts = d.window_starts(32)
    assert len(starts) == 20_000 - 32 + 1


def test_collection_is_seeded(tmp_path):
    from sim_client.worlds.maze2d.collect import MazeCollectConfig, collect_maze2d

    a = collect_maze2d(MazeCollectConfig(steps=500, seed=4), progress=False)
    b = collect_maze2d(MazeCollectConfig(steps=500, seed=4), progress=False)
    c = collect_maze2d(MazeCollectConfig(steps=500, seed=5), progress=False)
    assert np.array_equal(a["observations"], b["observations"])
    assert not np.array_equal(a["observations"], c["observations"])


def test_missing_dataset_is_a_clear_error(tmp_path):
    with pytest.raises(DatasetError, match="not an MSTT dataset"):
        load_offline(tmp_path)


def test_show_data_png(maze_data_dir, tmp_path, capsys):
    png = tmp_path / "d.png"
    assert sim_main(["show-data", "--data", str(maze_data_dir), "--out", str(png)]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert png.stat().st_size > 10_000
    cov = out["route_coverage"]
    assert cov["total"] == 20_000 // 32 and all(cov[r] > 0 for r in "ABC")


@pytest.mark.parametrize("target,cells", [("T1", [(1, 2), (1, 3)]), ("T2", [(3, 2)]), ("T3", [(5, 3)])])
def test_builtin_demo_follows_open_route(target, cells):
    demo = maze2d_demo(target)
    visited = {tuple(c) for c in cell_of(demo)}
    assert all(c in visited for c in cells)
    assert np.linalg.norm(demo[-1] - [4, 4]) < 0.25 and len(demo) >= 32


@pytest.mark.parametrize("suffix", [".csv", ".json", ".npy", ".txt"])
def test_demo_cli_round_trip(tmp_path, suffix):
    path = tmp_path / f"demo{suffix}"
    assert sim_main(["demo", "--env", "maze2d", "--target", "T2", "--out", str(path)]) == 0
    demo = load_demo(path, "maze2d")
    assert demo.shape[1] == 2 and len(demo) > 100


def test_demo_text_formats(tmp_path):
    p = tmp_path / "hand.txt"
    p.write_text("# drawn by hand\n1.0 1.0\n1.0,1.5\n1.0 , 2.0\n\n1.0\t2.5\n")
    assert load_demo(p, "maze2d").tolist() == [[1, 1], [1, 1.5], [1, 2], [1, 2.5]]
    pts = polyline([(1, 1), (1, 4), (4, 4)], 0.05)
    assert np.allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), 0.05)


@pytest.mark.parametrize("content,problem", [
    ("", "empty"),
    ("1 2 3\n1 2 3\n", "expected 2 numbers"),
    ("1 2\nfoo bar\n", "non-numbers"),
    ("1 2\nnan 2\n", "not finite"),
    ("1 2\n9 9\n", "outside"),
    ("1 2\n1 2 3\n", "has 3 numbers"),
])
def test_bad_demo_files(tmp_path, content, problem):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    with pytest.raises(DemoError, match=problem) as e:
        load_demo(p, "maze2d")
    msg = str(e.value)
    assert str(p) in msg and "\n" not in msg


def test_bad_demo_json_and_npy(tmp_path):
    j = tmp_path / "d.json"
    j.write_text('[[1, 2], ["a", 3]]')
    with pytest.raises(DemoError, match="non-numbers"):
        load_demo(j, "maze2d")
    j.write_text("{not json")
    with pytest.raises(DemoError, match="cannot read"):
        load_demo(j, "maze2d")
    n = tmp_path / "d.npy"
    np.save(n, np.zeros((5, 3)))
    with pytest.raises(DemoError, match="expected 2 numbers"):
        load_demo(n, "maze2d")
    with pytest.raises(DemoError, match="no such file"):
        load_demo(tmp_path / "nope.csv", "maze2d")


def test_sim_client_imports_without_torch():
    import subprocess
    import sys

    code = ("import sys, sim_client, sim_client.cli, sim_client.demos, sim_client.data, shared, shared.dataset;"
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True)
