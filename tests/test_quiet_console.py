"""A quiet console: third-party prints and warnings answered at their source (MiniWorld's
multisample fallback print, gymnasium-robotics' Adroit notice, Minari's dataset-metadata warnings),
while the project's own output stays."""
from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=180)


def test_making_the_mujoco_worlds_prints_no_adroit_notice():
    r = _run("import gymnasium as gym, sim_client\n"
             "for i in ('mstt/Maze2D-T1-v0', 'mstt/FetchReachBox-Target-v0'):\n"
             "    e = gym.make(i); e.reset(seed=0); e.close()\n"
             "print('made')")
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "made" and "Adroit" not in r.stderr, r.stderr


def test_building_visualnav_envs_prints_nothing():
    pytest.importorskip("sim_client.worlds.visualnav.env")    # (headless EGL before miniworld loads)
    r = _run("from sim_client.worlds.visualnav.env import VisualNavEnv\n"
             "for v in ('Source', 'Target', 'Target'):\n"
             "    e = VisualNavEnv(v); e.reset(seed=0); e.close()\n"
             "print('built')")
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "built", r.stdout           # no "Falling back to num_samples=4"


def test_collect_raises_no_minari_warning(tmp_path):
    from sim_client.data import collect_to_minari

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        meta = collect_to_minari("maze2d", tmp_path / "d", steps=600, seed=0, progress=False)
    assert meta["n_steps"] == 600
    minari_warnings = [str(w.message) for w in caught if "minari" in (w.filename or "")]
    assert minari_warnings == []
    import json

    md = json.loads(next((tmp_path / "d").rglob("metadata.json")).read_text())
    assert "mstt/Maze2D-T1-v0" in md["eval_env_spec"]        # the dataset names its evaluation world
