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


# ---------------------------------------------------------------------------- versions and declarations

import ast  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import tomllib  # noqa: E402

import pytest  # noqa: E402

PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
EXTRAS = PYPROJECT["project"]["optional-dependencies"]


def _req_names(reqs) -> dict:
    from packaging.requirements import Requirement

    out = {}
    for r in reqs:
        req = Requirement(r)
        if req.name != "mstt":
            out[req.name.lower().replace("_", "-")] = req
    return out


BASE = _req_names(PYPROJECT["project"]["dependencies"])
ROLE = {name: {**BASE, **_req_names(reqs)} for name, reqs in EXTRAS.items()}
ROLE["all"] = {**ROLE["sim"], **ROLE["server"], **ROLE.get("studio", {}), **ROLE.get("cluster", {})}


def _constraints() -> dict:
    out = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, _, version = line.partition("==")
            assert version, f"constraints.txt: {line!r} is not an exact pin"
            out[name.strip().lower().replace("_", "-")] = version.strip()
    return out


def test_makefile_installs_with_the_constraints_file():
    make = (ROOT / "Makefile").read_text()
    install = [ln for ln in make.splitlines() if "pip install" in ln]
    assert install and all("-c constraints.txt" in ln for ln in install), install
    assert re.search(r"^\$\(BIN\)/\.installed:.*constraints\.txt", make, re.M)      # re-installs when pins move


def test_pyproject_has_ranges_and_every_pin_is_inside_its_range():
    everything = {**ROLE["all"], **ROLE["test"]}
    for name, req in everything.items():
        assert not any(s.operator in ("==", "===") for s in req.specifier), f"pyproject.toml pins {req}"
    pins = _constraints()
    for name, version in pins.items():
        if name in everything:
            assert everything[name].specifier.contains(version, prereleases=True), (name, version)
    missing = sorted(set(everything) - set(pins))
    assert not missing, f"constraints.txt has no pin for {missing}"


def _own_packages(folder: Path) -> list:
    """Folders under ``folder`` that are packages of their own (a pyproject.toml: examples/plugin_world)."""
    return [p.parent for p in folder.rglob("pyproject.toml") if p.parent != ROOT]


def _imports(folder: Path, local_extra=()) -> dict:
    """top-level module -> files importing it, for the third-party imports under ``folder`` (not in
    a package of its own below it)."""
    local = {"shared", "sim_client", "planner_server", "tests", "benchmarks", "examples", "compose", *local_extra}
    own = [d for d in _own_packages(folder) if d != folder]
    out: dict = {}
    for p in folder.rglob("*.py"):
        if any(d in p.parents for d in own):
            continue
        for node in ast.walk(ast.parse(p.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module else [])
            beside = {q.stem for q in p.parent.glob("*.py")}    # a script importing the module next to it
            for n in names:
                top = n.split(".")[0]
                if top not in sys.stdlib_module_names and top not in local | beside and top != "__future__":
                    out.setdefault(top, set()).add(str(p.relative_to(ROOT)))
    return out


# which extra each folder's imports must be declared in; the documented exceptions beside
ROLES = {"shared": ("client", {"minari": "sim,server"}),      # the dataset loader (imported lazily), both roles
         "sim_client": ("sim", {"torch": "server",             # sim-client eval --in-process loads a planner
                                "starlette": "studio", "uvicorn": "studio", "websockets": "studio",  # the studio page
                                "ray": "cluster"}),                    # sim-client --ray (sim_client/cluster.py)
         "planner_server": ("server", {}),
         "compose": ("sim", {}),
         "examples": ("client", {}),
         "benchmarks": ("all", {"playwright": "test"}),             # bench_studio drives the browser
         "tests": ("all", {"pytest": "test", "packaging": "test", "playwright": "test"})}


@pytest.mark.parametrize("folder", sorted(ROLES))
def test_every_imported_package_is_declared_in_its_role(folder):
    import importlib.metadata as md

    dists = md.packages_distributions()
    role, exceptions = ROLES[folder]
    declared = ROLE[role] if role != "client" else BASE
    for module, files in sorted(_imports(ROOT / folder).items()):
        names = [d.lower().replace("_", "-") for d in dists.get(module, [module])]
        if module in exceptions:
            for extra in exceptions[module].split(","):
                assert any(n in ROLE[extra] for n in names), (folder, module, extra)
            continue
        assert any(n in declared for n in names), f"{folder} imports {module} ({sorted(files)[0]}) but " \
                                                  f"pyproject.toml's {role} role does not declare {names}"


@pytest.mark.parametrize("pkg", [p.name for p in _own_packages(ROOT / "examples")])
def test_an_example_package_declares_what_it_imports(pkg):
    folder = ROOT / "examples" / pkg
    meta = tomllib.loads((folder / "pyproject.toml").read_text())
    declared = set(_req_names(meta["project"].get("dependencies", [])))
    mine = {p.parent.name for p in folder.rglob("__init__.py")}
    for module, files in sorted(_imports(folder, local_extra=mine).items()):
        assert module.lower().replace("_", "-") in declared, f"examples/{pkg} imports {module} ({sorted(files)[0]})"


def test_license_and_citation():
    text = (ROOT / "LICENSE").read_text()
    assert "Apache License" in text and "Version 2.0, January 2004" in text and "END OF TERMS AND CONDITIONS" in text
    assert PYPROJECT["project"]["license"] == {"text": "Apache-2.0"}
    yaml = pytest.importorskip("yaml")
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["license"] == "Apache-2.0"
    assert cff["version"] == PYPROJECT["project"]["version"]
    assert cff["preferred-citation"]["title"] == "Masked Skill Token Training for Hierarchical Off-Dynamics Transfer"


MACHINE_PATH = re.compile(r'"(/|~/|[A-Za-z]:[\\/])[^"]*"')


def test_no_machine_path_in_any_shipped_json():
    shipped = [p for p in (ROOT / "planner_server").rglob("*.json")] + list(ROOT.glob("*.json"))
    assert shipped
    for p in shipped:
        text = p.read_text()
        assert not MACHINE_PATH.search(text), f"{p.relative_to(ROOT)}: {MACHINE_PATH.search(text).group(0)}"
    for mf in (ROOT / "planner_server" / "embedded").glob("*/manifest.json"):
        m = json.loads(mf.read_text())
        assert m.get("dataset_id") and re.fullmatch(r"[0-9a-f]{64}", m.get("dataset_sha256", "")), mf
        assert "dataset_path" not in m and "/" not in m["command"].replace("mstt/", ""), mf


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
