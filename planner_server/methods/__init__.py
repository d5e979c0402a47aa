"""The method registry: one line per method, ``name -> "package:METHOD"`` (imported on first use).

Adding a method = a folder ``planner_server/methods/<name>/`` whose package defines ``METHOD`` (a
:class:`planner_server.methods.base.Method`) plus one line here, or, from an installed package, an
entry point in the group ``mstt.methods`` (``name = "package.module:METHOD"``). An artifact folder's
``config.json`` names its method (``"method"``; folders without it are MSTT's), and
:func:`load_planner` dispatches on it, so the service and ``sim-client eval`` serve any method.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

from planner_server.methods.base import Method
from shared.registry import Registry

_REGISTRY: Registry[Method] = Registry("method", {
    "mstt": "planner_server.methods.mstt:METHOD",
    "mstt_visual": "planner_server.methods.mstt_visual:METHOD",
    "id_visual": "planner_server.methods.id_visual:METHOD",
    "bc": "planner_server.methods.bc:METHOD",
    "bc_ta": "planner_server.methods.bc:BC_TA",
    "diffuser": "planner_server.methods.diffuser:METHOD",
    "diffuser_t": "planner_server.methods.diffuser:DIFFUSER_T",
    "dara": "planner_server.methods.dara:METHOD",
    "diffuser_visual": "planner_server.methods.diffuser_visual:METHOD",
    "diffuser_t_visual": "planner_server.methods.diffuser_visual:DIFFUSER_T_VISUAL",
}, group="mstt.methods")      # installed plug-ins add methods through this entry-point group

EMBEDDED = Path(__file__).resolve().parent.parent / "embedded"


def method_names() -> List[str]:
    return _REGISTRY.names()


def register_method(name: str, entry) -> None:
    """Add a method (``"package.module:ATTR"`` or a :class:`Method`); used by plug-ins and tests."""
    _REGISTRY.add(name, entry)


def get_method(name: str) -> Method:
    return _REGISTRY.get(name)


def artifact_method(path) -> str:
    """The method an artifact folder was trained with (its ``config.json``'s ``"method"``)."""
    from planner_server.artifacts import CONFIG, ArtifactError

    cfg = Path(path) / CONFIG
    if not cfg.is_file():
        raise ArtifactError(f"{path}: not an artifact folder (no {CONFIG}); train one with 'mstt-train'")
    return json.loads(cfg.read_text()).get("method", "mstt")


def load_planner(path, plan_overrides: Optional[dict] = None, device: str = "cpu"):
    """Load (and verify) any method's artifact folder as a planner (the contract in ``methods/base.py``)."""
    return get_method(artifact_method(path)).load(path, plan_overrides=plan_overrides, device=device)


def embedded_artifacts() -> List[Path]:
    """The artifact folders shipped inside the package (one per world)."""
    from planner_server.artifacts import MANIFEST

    if not EMBEDDED.is_dir():
        return []
    return sorted(p for p in EMBEDDED.iterdir() if (p / MANIFEST).is_file())
