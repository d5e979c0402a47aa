"""The method registry: name -> "module:attribute" of its ``Method`` entry (imported on first use)."""
from __future__ import annotations

import importlib
from pathlib import Path
from typing import Dict, List, Optional

from planner_server.methods.base import Method

_ENTRIES: Dict[str, str] = {
    "mstt": "planner_server.methods.mstt:METHOD",
    "bc": "planner_server.methods.bc:BC",
    "bc_ta": "planner_server.methods.bc:BC_TA",
    "diffuser": "planner_server.methods.diffuser:DIFFUSER",
    "diffuser_t": "planner_server.methods.diffuser:DIFFUSER_T",
    "dara": "planner_server.methods.dara:DARA",
}
DEFAULT_METHOD = "mstt"      # an artifact folder whose config.json names no method
_LOADED: Dict[str, Method] = {}


def method_names() -> List[str]:
    return list(_ENTRIES)


def register_method(name: str, entry: str) -> None:
    """Add a method (``"package.module:ATTR"``); used by plug-ins and tests."""
    _ENTRIES[name] = entry
    _LOADED.pop(name, None)


def get_method(name: str) -> Method:
    if name not in _ENTRIES:
        raise KeyError(f"unknown method {name!r}; known: {', '.join(_ENTRIES)}")
    if name not in _LOADED:
        mod, _, attr = _ENTRIES[name].partition(":")
        _LOADED[name] = getattr(importlib.import_module(mod), attr)
    return _LOADED[name]


def artifact_method(path) -> str:
    """The method an artifact folder holds (its config.json's ``method``)."""
    from planner_server import artifacts as art

    return str(art.load_config(Path(path)).get("method", DEFAULT_METHOD))


def load_artifacts(path, plan_overrides: Optional[dict] = None):
    """Load any method's artifact folder: dispatch on config.json's ``method``."""
    name = artifact_method(path)
    try:
        method = get_method(name)
    except ImportError:
        if name != DEFAULT_METHOD:
            raise
        # until MSTT's own entry lands in planner_server/methods/mstt/ (house issue #10)
        from planner_server.planner import load_planner

        return load_planner(path, plan_overrides=plan_overrides)
    return method.load(path, plan_overrides)
