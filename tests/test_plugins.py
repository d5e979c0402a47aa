"""A world from outside the repo: ``examples/plugin_world`` (its own ``pyproject.toml``, entry point
``mstt.worlds``) is installed into a temporary folder and goes collect -> tiny train -> eval through
the CLIs, and the registry reads plug-ins without letting one replace a built-in entry."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from shared.registry import Registry

ROOT = Path(__file__).resolve().parents[1]


def _run(args, env, timeout=600):
    p = subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"{args[:3]} failed ({p.returncode}):\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}"
    return p


@pytest.mark.slow
def test_the_example_plugin_world_installs_and_goes_through_the_clis(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(ROOT / "examples" / "plugin_world", src)
    site = tmp_path / "site"
    _run(["-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--target", str(site), str(src)],
         dict(os.environ, PIP_DISABLE_PIP_VERSION_CHECK="1"))
    eps = (next(site.glob("mstt_pointmass-*.dist-info")) / "entry_points.txt").read_text()
    assert "[mstt.worlds]" in eps and "pointmass = mstt_pointmass:WORLD" in eps
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(ROOT)]))
    listed = _run(["-m", "sim_client.cli", "collect", "--help"], env)
    assert "pointmass" in listed.stdout                      # the world is a choice of every CLI
    data, art, res = tmp_path / "data", tmp_path / "art", tmp_path / "eval.json"
    _run(["-m", "sim_client.cli", "collect", "--env", "pointmass", "--steps", "3000", "--out", str(data), "--quiet"], env)
    assert json.loads((data / "mstt_dataset.json").read_text())["world"] == "pointmass"
    _run(["-m", "planner_server.train_cli", "--data", str(data), "--out", str(art), "--tiny", "--quiet"], env)
    cfg = json.loads((art / "config.json").read_text())
    assert cfg["spec"]["name"] == "pointmass" and cfg["mstt"]["tokenizer"]["codebook_size"] == 32   # its preset
    _run(["-m", "sim_client.cli", "eval", "--env", "pointmass", "--episodes", "2", "--in-process", "--artifacts",
          str(art), "--json", str(res), "--png-dir", "", "--quiet"], env)
    out = json.loads(res.read_text())["pointmass"]["Wall"]
    assert out["episodes"] == 2 and out["decisions"] > 0 and 0 < out["feasible_tokens"] <= 32
    # gymnasium knows the plug-in's ids after `import sim_client.worlds`
    code = "import sim_client.worlds, gymnasium as g; e = g.make('pointmass/PointMass-Wall-v0'); print(e.reset(seed=0)[0]['observation'])"
    assert "[" in _run(["-c", code], env).stdout


def test_plugins_never_replace_a_built_in_entry(tmp_path, monkeypatch, caplog):
    info = tmp_path / "x-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: x-plugins\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[mstt.test]\nbuiltin = nowhere:THING\nextra = json:dumps\nbroken = nosuchmodule:X\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    reg = Registry("thing", {"builtin": "json:loads"}, group="mstt.test")
    with caplog.at_level("WARNING"):
        assert reg.names() == ["builtin", "broken", "extra"]
    assert "skipped" in caplog.text and reg.get("builtin") is json.loads
    assert reg.get("extra") is json.dumps and reg.origin("extra") == "x-plugins" and reg.origin("builtin") == "built-in"
    with pytest.raises(ImportError, match="x-plugins"):
        reg.get("broken")
