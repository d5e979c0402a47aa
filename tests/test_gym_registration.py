"""Gymnasium conventions: every world's ids are registered through each documented import path, and
Gymnasium's own ``check_env`` passes on every registered id (VisualNav's observation is an image)."""
from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from sim_client.worlds import get_world, world_names  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ALL_IDS = sorted(i for w in world_names() for i in get_world(w).env_ids.values())


def _ids_after(code: str) -> set:
    """The mstt ids in Gymnasium's registry after ``code`` runs in a fresh interpreter."""
    r = subprocess.run([sys.executable, "-c", code + "\nimport gymnasium\n"
                        "print('\\n'.join(k for k in gymnasium.registry if k.startswith('mstt/')))"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    return set(r.stdout.split())


def test_import_gymnasium_alone_registers_nothing():
    # (documented: there is no Gymnasium plug-in entry point)
    assert _ids_after("import gymnasium") == set()


@pytest.mark.parametrize("code", ["import sim_client", "import sim_client.worlds",
                                  "import gymnasium as gym\nenv = gym.make('sim_client.worlds:mstt/Maze2D-T1-v0')\n"
                                  "assert env.spec.id == 'mstt/Maze2D-T1-v0'\nenv.close()"])
def test_every_world_id_is_registered_through_each_import_path(code):
    assert _ids_after(code) == set(ALL_IDS)


def test_visualnav_observation_is_an_image():
    env = gym.make(get_world("visualnav").env_id("Target"))
    try:
        assert env.observation_space == gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)
        obs, _ = env.reset(seed=0)
        assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8
        # so Gymnasium's image wrappers apply as they are
        gray = gym.wrappers.GrayscaleObservation(env)
        assert gray.reset(seed=0)[0].shape == (64, 64)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_check_env(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")      # e.g. PointMaze's unbounded observation boxes
            check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()
