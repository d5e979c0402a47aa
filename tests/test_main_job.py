"""The README's main job, end to end through Zenoh, on the embedded default (1 episode per target)."""
import json
import os
import socket
import subprocess
import sys

import pytest

from planner_server.methods import embedded_artifacts


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(not any(p.name == "maze2d" for p in embedded_artifacts()), reason="no embedded artifacts")
def test_main_job_through_zenoh_matches_in_process(tmp_path):
    env = dict(os.environ, MSTT_EPISODES="1", MSTT_PORT=str(free_port()), MSTT_OUT=str(tmp_path / "zenoh"))
    r = subprocess.run([sys.executable, "-m", "sim_client.main_job"], env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "paper MSTT" in r.stdout and "over Zenoh" in r.stdout
    zen = json.loads((tmp_path / "zenoh" / "eval_maze2d.json").read_text())["maze2d"]
    assert set(zen) == {"T1", "T2", "T3"}
    for t in ("T1", "T2", "T3"):
        assert (tmp_path / "zenoh" / f"maze2d_{t}.png").is_file()
    from sim_client.cli import main as sim_main

    out = tmp_path / "inproc.json"
    assert sim_main(["eval", "--env", "maze2d", "--episodes", "1", "--in-process", "--json", str(out), "--png-dir", "",
                     "--quiet"]) == 0
    inp = json.loads(out.read_text())["maze2d"]
    for t in ("T1", "T2", "T3"):
        for k in ("goal_rate", "return_mean", "steps_mean"):
            assert inp[t][k] == zen[t][k], (t, k)
    # FetchReach, served by the same server
    zf = json.loads((tmp_path / "zenoh" / "eval_fetch.json").read_text())["fetch"]["Target"]
    assert (tmp_path / "zenoh" / "fetch_Target.png").is_file()
    out = tmp_path / "inproc_fetch.json"
    assert sim_main(["eval", "--env", "fetch", "--episodes", "1", "--in-process", "--json", str(out),
                     "--png-dir", "", "--quiet"]) == 0
    fi = json.loads(out.read_text())["fetch"]["Target"]
    for k in ("goal_rate", "return_mean", "steps_mean", "cost_mean", "failure_rate"):
        assert fi[k] == zf[k], k
    # VisualNav (image states and an image demo on the wire), when its embedded artifacts are shipped
    vz = tmp_path / "zenoh" / "eval_visualnav.json"
    if any(p.name == "visualnav" for p in embedded_artifacts()):
        zv = json.loads(vz.read_text())["visualnav"]["Target"]
        out = tmp_path / "inproc_visualnav.json"
        assert sim_main(["eval", "--env", "visualnav", "--episodes", "1", "--in-process", "--json", str(out),
                         "--png-dir", "", "--quiet"]) == 0
        vi = json.loads(out.read_text())["visualnav"]["Target"]
        for k in ("goal_rate", "steps_mean", "path_cost_mean"):
            assert vi[k] == zv[k], k
