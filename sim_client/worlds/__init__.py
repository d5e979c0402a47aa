"""The world registry: one line per world, ``name -> "package:ENTRY"`` (imported on first use).

Adding a world = a folder ``sim_client/worlds/<name>/`` whose package defines ``WORLD`` (a
:class:`sim_client.worlds.base.World`) plus one line here (docs/architecture.md). Generic code asks
:func:`get_world`. Importing this package registers every world's Gymnasium ids, once, in
:func:`register_all` (as Gymnasium-Robotics does: ``import sim_client.worlds`` or
``gym.make("sim_client.worlds:mstt/Maze2D-T1-v0")``); the env classes load only when made.
"""
from __future__ import annotations

import importlib
from typing import Dict, List

from sim_client.worlds.base import World

_ENTRIES: Dict[str, str] = {
    "maze2d": "sim_client.worlds.maze2d:WORLD",
    "fetch": "sim_client.worlds.fetch:WORLD",
}
_LOADED: Dict[str, World] = {}


def world_names() -> List[str]:
    return list(_ENTRIES)


def register_world(name: str, entry) -> World:
    """Add a world, ``"package.module:ATTR"`` or a :class:`World` (plug-ins and tests), and register its ids."""
    if isinstance(entry, World):
        _LOADED[name] = entry
        _ENTRIES[name] = f"<object {name}>"
    else:
        _ENTRIES[name] = entry
        _LOADED.pop(name, None)
    world = get_world(name)
    if world.name != name:
        unregister_world(name)
        raise ValueError(f"world entry is named {world.name!r}, not {name!r}")
    world.register()
    return world


def unregister_world(name: str) -> None:
    _ENTRIES.pop(name, None)
    _LOADED.pop(name, None)


def get_world(name: str) -> World:
    if name not in _ENTRIES:
        raise ValueError(f"unknown world {name!r}; known: {', '.join(_ENTRIES)}")
    if name not in _LOADED:
        mod, _, attr = _ENTRIES[name].partition(":")
        _LOADED[name] = getattr(importlib.import_module(mod), attr)
    return _LOADED[name]


def register_all() -> None:
    """Register every world's Gymnasium ids (idempotent)."""
    for name in _ENTRIES:
        get_world(name).register()


register_all()
