"""A new world through the registry alone: a tiny 2-D point world defined in this file is registered,
then collected, trained (tiny MSTT) and evaluated with the real CLIs, touching no other file."""
import json
import re
from functools import partial
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from shared.specs import WorldSpec
from sim_client.worlds import base, get_world, register_world, unregister_world, world_names

ROOT = Path(__file__).resolve().parents[1]

SPEC = WorldSpec(name="toy", state_dim=2, action_dim=2, skill_slice=(0, 2), horizon=8, goal=(1.0, 1.0),
                 goal_radius=0.15, episode_len=60, reward_kind="inside_goal", bounds_low=(0.0, 0.0),
                 bounds_high=(1.2, 1.2), max_step=0.05, targets=("T",))
STEP = 0.05


class ToyEnv(gym.Env):
    """A point in [0, 1.2]^2 moved by 0.05 * action; in target T the half y > 0.6 of x < 0.5 is a wall."""

    def __init__(self, variant="Source"):
        self.variant = variant
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        box = spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.observation_space = spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})
        self.p = np.zeros(2)

    def _obs(self):
        return {"observation": self.p.copy(), "achieved_goal": self.p.copy(), "desired_goal": np.asarray(SPEC.goal)}

    def _info(self):
        return {"success": bool(np.linalg.norm(self.p - SPEC.goal) <= SPEC.goal_radius)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.p = np.array([0.1, 0.1]) + self.np_random.uniform(-0.02, 0.02, 2)
        return self._obs(), self._info()

    def step(self, action):
        nxt = np.clip(self.p + STEP * np.clip(np.asarray(action, float), -1, 1), 0.0, 1.2)
        if not (self.variant == "T" and nxt[0] < 0.5 and nxt[1] > 0.6):
            self.p = nxt
        info = self._info()
        return self._obs(), float(info["success"]), False, False, info


IDS = {"Source": "mstt-test/Toy-Source-v0", "T": "mstt-test/Toy-T-v0"}


register = partial(base.register_ids, IDS, "tests.test_toy_world:ToyEnv", SPEC.episode_len)


def collect(steps, seed, progress=False):
    rng = np.random.default_rng(seed)
    env = ToyEnv("Source")
    obs, _ = env.reset(seed=seed)
    o = [obs["observation"]]
    acts = []
    goal = rng.uniform(0, 1.2, 2)
    for _ in range(steps):
        if np.linalg.norm(goal - env.p) < 0.05:
            goal = rng.uniform(0, 1.2, 2)
        a = np.clip((goal - env.p) / STEP + rng.normal(0, 0.3, 2), -1, 1)
        obs, *_ = env.step(a)
        acts.append(a)
        o.append(obs["observation"])
    o = np.asarray(o)
    return ({"observations": o, "actions": np.asarray(acts), "rewards": SPEC.reward(o[1:])},
            {"controller": "noisy-p", "chunk": 1000})


def obs_builder(stream, sl):
    o = stream["observations"][sl].astype(np.float64)
    return {"observation": o, "achieved_goal": o.copy(), "desired_goal": np.broadcast_to(SPEC.goal, o.shape).copy()}


def demo(target, seed=0):
    from sim_client.demos import polyline

    return polyline([[0.1, 0.1], [0.8, 0.1], [1.0, 1.0]], 0.04)


WORLD = base.World(spec=SPEC, env_ids=IDS, register=register, collect=collect, obs_builder=obs_builder, demo=demo,
                   dataset_id="mstt-test/toy-source-v0", description="a toy point world (test)",
                   columns=(base.Column("Return", "return"), base.Column("Goal", "goal_rate", "percent")),
                   paper={"mstt": {"T": {"Return": "1.0±0.0", "Goal": "100%"}}},
                   train_presets={"mstt": {"tokenizer.codebook_size": 32, "plan.replan_every": 4}})


@pytest.fixture
def toy_world():
    register_world("toy", WORLD)
    yield get_world("toy")
    unregister_world("toy")


@pytest.mark.slow
def test_new_world_collect_train_eval_through_the_registry(toy_world, tmp_path, capsys):
    from planner_server.train_cli import main as train_main
    from sim_client.cli import main as sim_main

    assert "toy" in world_names()
    data, art, res = tmp_path / "data", tmp_path / "art", tmp_path / "eval.json"
    assert sim_main(["collect", "--env", "toy", "--steps", "3000", "--out", str(data), "--quiet"]) == 0
    meta = json.loads((data / "mstt_dataset.json").read_text())
    assert meta["world"] == "toy" and meta["spec"]["horizon"] == 8
    assert train_main(["--data", str(data), "--out", str(art), "--tiny", "--quiet"]) == 0
    cfg = json.loads((art / "config.json").read_text())
    assert cfg["method"] == "mstt" and cfg["mstt"]["tokenizer"]["codebook_size"] == 32   # the world's preset
    assert cfg["mstt"]["plan"]["replan_every"] == 4
    capsys.readouterr()
    assert sim_main(["eval", "--env", "toy", "--episodes", "2", "--in-process", "--artifacts", str(art),
                     "--json", str(res), "--png-dir", "", "--quiet"]) == 0
    table = capsys.readouterr().out
    assert "paper MSTT: Return / Goal" in table and "1.0±0.0 / 100%" in table
    out = json.loads(res.read_text())["toy"]["T"]
    assert out["episodes"] == 2 and 0 < out["feasible_tokens"] <= 32 and out["decisions"] > 0


def test_unknown_world_is_a_clear_error(capsys):
    from sim_client.cli import main as sim_main

    with pytest.raises(SystemExit):
        sim_main(["collect", "--env", "nowhere", "--steps", "10", "--out", "x"])
    assert "invalid choice: 'nowhere'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown world 'nowhere'"):
        get_world("nowhere")


GENERIC = ["sim_client/runner.py", "sim_client/data.py", "sim_client/demos.py", "sim_client/evaluate.py",
           "sim_client/cli.py", "sim_client/main_job.py", "sim_client/plots.py", "sim_client/parallel.py",
           "sim_client/cluster.py", "sim_client/results.py", "sim_client/sweep.py", "planner_server/train_cli.py",
           "planner_server/artifacts.py", "planner_server/methods/__init__.py", "planner_server/methods/base.py",
           *[f"planner_server/components/{m}.py" for m in ("config", "training", "nn", "normalize", "tokenizer",
                                                             "frames", "unet", "reactive", "demos")],
           "planner_server/methods/mstt/config.py", "planner_server/methods/mstt/planner.py",
           "sim_client/scene.py", "sim_client/video.py", "sim_client/studio/__init__.py", "sim_client/studio/core.py",
           "sim_client/studio/server.py", "sim_client/studio/static/studio.js", "sim_client/studio/static/index.html"]


@pytest.mark.parametrize("path", GENERIC)
def test_generic_code_names_no_world(path):
    names = [n for n in world_names() if n != "toy"]
    text = (ROOT / path).read_text()
    hits = [m.group(0) for n in names for m in re.finditer(rf"[\"']{n}[\"']", text)]
    assert not hits, f"{path} names a world: {hits}"
