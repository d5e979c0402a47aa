"""The method side as one house: every method package has the same shape and imports no other
method, the service probes no planner, one config mechanism, and a new method defined in this file
reaches every CLI (train, serve over Zenoh, evaluate) through the ``mstt.methods`` entry point,
touching no other file."""
from __future__ import annotations

import ast
import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from planner_server.components.config import Config, ConfigError, check
from planner_server.methods import method_names
from planner_server.methods.base import BasePlanner, DemoContext, Method, PlannerInfo, check_contexts, seed_list

ROOT = Path(__file__).resolve().parents[1]
METHODS = ROOT / "planner_server" / "methods"
PACKAGES = sorted(p.name for p in METHODS.iterdir() if (p / "__init__.py").is_file())


# ---------------------------------------------------------------------------- the house


def _imports(path: Path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            yield node.module
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name


@pytest.mark.parametrize("package", PACKAGES)
def test_no_method_imports_another(package):
    others = set(PACKAGES) - {package}
    bad = [(str(f.relative_to(ROOT)), m) for f in sorted((METHODS / package).rglob("*.py")) for m in _imports(f)
           if m.startswith("planner_server.methods.") and m.split(".")[2] in others]
    assert not bad, f"{package} imports other methods (move the shared part to planner_server/components): {bad}"


@pytest.mark.parametrize("package", PACKAGES)
def test_every_method_package_has_the_same_shape(package):
    d = METHODS / package
    assert (d / "config.py").is_file() and (d / "planner.py").is_file()
    assert (d / "model.py").is_file() or (d / "models").is_dir()
    assert (d / "train.py").is_file() or (d / "train").is_dir()
    assert not (d / "cli.py").exists() and not (d / "__main__.py").exists()     # one training CLI: mstt-train
    import importlib

    mod = importlib.import_module(f"planner_server.methods.{package}")
    assert isinstance(mod.METHOD, Method) and mod.METHOD.config is not None


def test_every_registered_method_is_a_method_with_a_config():
    from planner_server.methods import get_method

    for name in method_names():
        m = get_method(name)
        assert isinstance(m, Method) and m.name == name and callable(m.config)


def test_the_service_probes_no_planner():
    src = (ROOT / "planner_server" / "service.py").read_text()
    assert "getattr(" not in src and "hasattr(" not in src


@dataclass
class _Inner(Config):
    flag: bool = True
    dims: tuple = (1, 2)


@dataclass
class _Outer(Config):
    steps: int = 3
    inner: _Inner = None

    def __post_init__(self):
        if self.inner is None:
            self.inner = _Inner()

    def validate(self):
        check(self.steps >= 1, "steps must be >= 1")
        return self


def test_one_config_mechanism():
    c = _Outer().with_overrides({"inner.flag": False})
    assert c.inner.flag is False                         # 'false' is False (no bool('false') == True)
    c = _Outer.from_dict(json.loads(json.dumps(_Outer().to_dict())))
    assert isinstance(c.inner, _Inner) and c.inner.dims == (1, 2)
    with pytest.raises(ConfigError, match="unknown"):
        _Outer().with_overrides({"inner.nope": 1})
    with pytest.raises(ConfigError, match="expected a value like"):
        _Outer().with_overrides({"inner.flag": "yes"})
    with pytest.raises(ConfigError, match="steps must be"):
        _Outer.from_dict({"steps": 0})


@pytest.mark.parametrize("method", ["mstt", "bc", "diffuser", "dara"])
def test_print_config_shows_the_resolved_configuration(maze_data_dir, method, capsys):
    from planner_server.train_cli import main

    assert main(["--method", method, "--data", str(maze_data_dir), "--print-config", "--tiny",
                 "--set", f"{'tokenizer' if method == 'mstt' else method}.steps=7"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["method"] == method and out["env"] == "maze2d"
    cfg = out["config"]
    section = cfg["tokenizer"] if method == "mstt" else cfg[method]
    assert section["steps"] == 7
    if method == "mstt":
        assert cfg["plan"]["n_candidates"] == 16             # the tiny size over the world's preset
    if method == "diffuser":
        assert cfg["diffuser"]["horizon"] == 192 and cfg["diffuser"]["dim"] == 8     # the world's preset over tiny
    assert main(["--method", method, "--data", str(maze_data_dir), "--print-config", "--set", "nosuch.x=1"]) == 2


@pytest.mark.parametrize("env", ["maze2d", "fetch"])
def test_print_config_of_a_world_needs_no_dataset_and_matches_the_embedded_artifacts(env, capsys):
    """``mstt-train --env ENV --print-config`` (no --data): the world's preset, which is the embedded
    artifacts' configuration (so the shipped recipe trains what ships), read as the planner reads it
    (fields a folder predates take their defaults). Both ship a goal-conditioned critic."""
    from planner_server import artifacts as art
    from planner_server.methods import embedded_artifacts
    from planner_server.methods.mstt.config import MSTTConfig
    from planner_server.train_cli import main

    assert main(["--env", env, "--print-config"]) == 0
    cfg = json.loads(capsys.readouterr().out)["config"]
    (folder,) = [p for p in embedded_artifacts() if p.name == env]
    shipped = json.loads(json.dumps(MSTTConfig.from_dict(art.load_config(folder)["mstt"]).to_dict()))
    assert cfg == shipped
    assert MSTTConfig.from_dict(art.load_config(folder)["mstt"]).critic.goal_conditioned is True
    assert main(["--env", env]) == 2
    assert "--data DIR is required" in capsys.readouterr().err


# ---------------------------------------------------------------------------- a new method


@dataclass
class FollowConfig(Config):
    """A toy method: a linear map from displacement to action, fitted by least squares, that steers
    toward the demo point ``lookahead`` ahead of the nearest one."""
    SECTION = "follow"

    ridge: float = 1e-3
    lookahead: float = 0.3

    def validate(self):
        check(self.ridge > 0 and self.lookahead > 0, "follow.ridge and follow.lookahead must be > 0")
        return self


class FollowPlanner(BasePlanner):
    def __init__(self, spec, cfg: FollowConfig, W: np.ndarray, manifest_hash: str):
        import dataclasses

        self.spec, self.cfg, self.W, self.manifest_hash = dataclasses.replace(spec, horizon=1), cfg, W, manifest_hash

    def info(self) -> PlannerInfo:
        return PlannerInfo(spec=self.spec, method="follow", manifest_hash=self.manifest_hash, needs_mask=False,
                           needs_demo=True, replan_every=1, extra={"lookahead": self.cfg.lookahead})

    def encode_demo(self, demo) -> DemoContext:
        demo = np.asarray(demo, dtype=np.float64)
        if demo.ndim != 2 or demo.shape[1] != self.spec.skill_dim or len(demo) < 2:
            raise ValueError(f"demo must be (T >= 2, {self.spec.skill_dim})")
        return DemoContext(mask=np.ones(1, bool), n_windows=0, data=demo)

    def plan_batch(self, states, contexts, seeds=None, n_candidates=None, goals=None, candidates=False):
        states = np.asarray(states, dtype=np.float32).reshape(-1, self.spec.state_dim)
        contexts = check_contexts(contexts, len(states), 1)
        seed_list(seeds, len(states))
        a, b = self.spec.skill_slice
        out = []
        for s, c in zip(states, contexts):
            d = c.data
            j = int(np.argmin(((d - s[a:b]) ** 2).sum(1)))
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(d[j:], axis=0), axis=1))])
            tgt = d[j + int(np.searchsorted(arc, self.cfg.lookahead).clip(0, len(arc) - 1))]
            act = np.clip(self.W @ (tgt - s[a:b]), -1, 1).astype(np.float32)
            out.append({"observations": s[None].copy(), "actions": act[None], "token": j, "q": 0.0, "n_feasible": 1,
                        "fallback": None, "diagnostics": {}})
        return out


def _follow_train(args, spec, data, world_preset=None):
    import torch

    from planner_server import artifacts as art
    from planner_server.components.config import resolve

    cfg = resolve(FollowConfig, args, world_preset)
    v = np.flatnonzero(data.valid)
    a, b = spec.skill_slice
    dp = data.observations[v + 1, a:b] - data.observations[v, a:b]
    act = data.actions[v]
    W = np.linalg.solve(dp.T @ dp + cfg.ridge * np.eye(dp.shape[1]), dp.T @ act).T      # act ~ W dp
    art.write_method_artifacts(args.out, "follow", spec, {"follow": cfg.to_dict()},
                               {"policy": {"W": torch.as_tensor(W, dtype=torch.float32)}}, {}, data.meta, 0)
    return {"out": str(args.out)}


def _follow_load(path, plan_overrides=None, device="cpu"):
    from planner_server import artifacts as art
    from planner_server.components.config import plan_overrides as apply
    from shared.specs import WorldSpec

    cfg_all, t, _ = art.read_method_artifacts(path, "follow", ["policy"])
    cfg = apply(FollowConfig.from_dict(cfg_all["follow"]), plan_overrides, fields=("lookahead",), section="follow")
    return FollowPlanner(WorldSpec.from_dict(cfg_all["spec"]), cfg, t["policy"]["W"].numpy().astype(np.float64),
                         art.manifest_hash(path))


def _follow_config(args, spec, world_preset=None):
    from planner_server.components.config import resolve

    return {"follow": resolve(FollowConfig, args, world_preset).to_dict()}


METHOD = Method(name="follow", train=_follow_train, load=_follow_load, needs_mask=False, config=_follow_config,
                description="toy: steer toward the demo point ahead (a test of the method plug-in path)")


def _plugin_path(tmp_path: Path) -> Path:
    """A folder that 'installs' this file's METHOD: a distribution's metadata with the entry point."""
    site = tmp_path / "site"
    info = site / "mstt_test_follow-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mstt-test-follow\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[mstt.methods]\nfollow = tests.test_methods:METHOD\n")
    return site


def _run(args, env, timeout=300):
    p = subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"{args[:3]} failed ({p.returncode}):\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}"
    return p


@pytest.mark.slow
def test_a_new_method_trains_serves_and_evaluates_through_the_clis(maze_data_dir, tmp_path):
    import os

    from shared.zenoh_config import free_port

    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(_plugin_path(tmp_path)), str(ROOT)]))
    art_dir = tmp_path / "follow"
    listed = _run(["-m", "planner_server.train_cli", "--method", "follow", "--data", str(maze_data_dir), "--help"], env)
    assert "--method" in listed.stdout and "follow" in listed.stdout
    _run(["-m", "planner_server.train_cli", "--method", "follow", "--data", str(maze_data_dir), "--out",
          str(art_dir), "--quiet", "--set", "follow.lookahead=0.4"], env)
    assert json.loads((art_dir / "config.json").read_text())["follow"]["lookahead"] == 0.4
    inproc = tmp_path / "in.json"
    _run(["-m", "sim_client.cli", "eval", "--env", "maze2d", "--targets", "T1", "--episodes", "2", "--in-process",
          "--artifacts", str(art_dir), "--json", str(inproc), "--png-dir", "", "--quiet"], env)
    ep, prefix = f"tcp/127.0.0.1:{free_port()}", f"t{os.getpid()}follow"
    server = subprocess.Popen([sys.executable, "-m", "planner_server.cli", "--artifacts", str(art_dir), "--listen", ep,
                               "--prefix", prefix], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    try:
        t0 = time.monotonic()
        lines = []
        for line in server.stdout:
            lines.append(line)
            if "ready:" in line:
                break
            assert time.monotonic() - t0 < 120, "".join(lines)
        assert server.poll() is None, "".join(lines)
        remote = tmp_path / "remote.json"
        _run(["-m", "sim_client.cli", "eval", "--env", "maze2d", "--targets", "T1", "--episodes", "2", "--connect", ep,
              "--prefix", prefix, "--json", str(remote), "--png-dir", "", "--quiet"], env)
    finally:
        server.terminate()
        server.wait(20)
    a = json.loads(inproc.read_text())["maze2d"]["T1"]
    b = json.loads(remote.read_text())["maze2d"]["T1"]
    assert a["episodes"] == b["episodes"] == 2 and a["decisions"] == b["decisions"] > 0
    for k in ("return_mean", "steps_mean", "goal_rate"):
        assert a[k] == b[k], k                      # the served method answers as the one in process
