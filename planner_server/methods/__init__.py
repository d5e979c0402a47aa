"""The method registry: name -> "module:attribute" of its ``Method`` entry (imported on first use)."""
from __future__ import annotations

import importlib
from typing import Dict, List

from planner_server.methods.base import Method

_ENTRIES: Dict[str, str] = {
    "mstt": "planner_server.methods.mstt:METHOD",
    "mstt_visual": "planner_server.methods.mstt_visual:METHOD",
}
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
