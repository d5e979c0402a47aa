"""Packaging by role: the protocol and the planner client import without the heavy packages of the
other roles (an external client installs only eclipse-zenoh, msgpack and numpy)."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

HEAVY = ("torch", "gymnasium", "gymnasium_robotics", "mujoco", "minari", "matplotlib", "safetensors", "tqdm")

BLOCK = f"""
import sys
HEAVY = {HEAVY!r}

class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in HEAVY:
            raise ImportError("blocked for this test: " + name)

sys.meta_path.insert(0, Block())
"""


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCK + code], cwd=ROOT, capture_output=True, text=True, timeout=60)


def test_client_role_needs_no_torch_no_simulator():
    r = _run("""
import importlib.util
import shared, shared.codec, shared.protocol, shared.overrides, shared.zenoh_config
import sim_client, sim_client.remote
spec = importlib.util.spec_from_file_location("external_client", "examples/external_client.py")
spec.loader.exec_module(importlib.util.module_from_spec(spec))
loaded = sorted(m for m in sys.modules if m.split(".")[0] in HEAVY)
print("heavy:", loaded)
""")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "heavy: []" in r.stdout


def test_the_block_really_blocks():
    r = _run("import torch")
    assert r.returncode != 0 and "blocked for this test: torch" in r.stderr


def test_world_registry_imports_no_simulator_until_used():
    code = """
import sys
import sim_client.worlds as W
names = W.world_names()
assert "mujoco" not in sys.modules and "gymnasium_robotics" not in sys.modules, sorted(sys.modules)
print(names)
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]


def test_ray_is_imported_only_where_work_goes_to_ray():
    """``mstt[cluster]`` is in ``[all]``, and nothing imports Ray until ``--ray`` / a sweep asks for it."""
    text = (ROOT / "pyproject.toml").read_text()
    assert 'cluster = [' in text and "cluster" in text.split("all = [")[1].split("]")[0]
    code = """
import sys
import sim_client.cli, sim_client.parallel, sim_client.evaluate, sim_client.results, sim_client.sweep, sim_client.cluster
sim_client.cli.build_parser()
assert "ray" not in sys.modules, "ray imported"
print("ok")
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr[-2000:]
