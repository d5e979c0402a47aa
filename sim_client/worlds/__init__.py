"""The world registry: one line per world, ``name -> "package:ENTRY"`` (imported on first use).

Adding a world = a folder ``sim_client/worlds/<name>/`` whose package defines ``WORLD`` (a
:class:`sim_client.worlds.base.World`) plus one line here (docs/architecture.md), or, from an
installed package, an entry point in the group ``mstt.worlds``. Generic code asks
:func:`get_world`. Importing this package registers every world's Gymnasium ids, once, in
:func:`register_all` (as Gymnasium-Robotics does), so ``import sim_client.worlds``,
``import sim_client`` (which imports this package where Gymnasium is installed) and
``gym.make("sim_client.worlds:mstt/Maze2D-T1-v0")`` each make every world's ids available; the env
classes (and their simulators) load only when an env is made. ``tests/test_gym_registration.py``
checks each of the three and runs Gymnasium's ``check_env`` on every id.
"""
from __future__ import annotations

from typing import List

from shared.registry import Registry
from sim_client.worlds.base import World

_REGISTRY: Registry[World] = Registry("world", {
    "maze2d": "sim_client.worlds.maze2d:WORLD",
    "fetch": "sim_client.worlds.fetch:WORLD",
    "visualnav": "sim_client.worlds.visualnav:WORLD",
    "maze": "sim_client.worlds.maze:WORLD",
    "maze2d_large": "sim_client.worlds.maze2d_large:WORLD",
}, group="mstt.worlds")       # installed plug-ins add worlds through this entry-point group


def world_names() -> List[str]:
    return _REGISTRY.names()


def get_world(name: str) -> World:
    return _REGISTRY.get(name)


def register_world(name: str, entry) -> World:
    """Add a world, ``"package.module:ATTR"`` or a :class:`World` (plug-ins and tests), and register its ids."""
    _REGISTRY.add(name, entry)
    world = get_world(name)
    if world.name != name:
        _REGISTRY.remove(name)
        raise ValueError(f"world entry is named {world.name!r}, not {name!r}")
    world.register()
    return world


def unregister_world(name: str) -> None:
    _REGISTRY.remove(name)


def configure_world(name: str, source: str) -> World:
    """Replace world ``name`` by the one its ``configure`` builds from ``source`` (``--map``) and
    register its ids; returns it."""
    world = get_world(name)
    if world.configure is None:
        raise ValueError(f"the {name} world takes no --map (only worlds built from a description do)")
    new = world.configure(source)
    if new.name != name:
        raise ValueError(f"configuring {name!r} gave a world named {new.name!r}")
    _REGISTRY.add(name, new)
    new.register()
    return new


def world_origin(name: str) -> str:
    """``"built-in"``, or the distribution of the installed plug-in that adds the world."""
    return _REGISTRY.origin(name)


def register_all() -> None:
    """Register every world's Gymnasium ids (idempotent). A plug-in world that cannot be loaded is
    reported and left out; the error comes again when it is used."""
    import logging

    for name in world_names():
        try:
            get_world(name).register()
        except ImportError as e:
            if world_origin(name) == "built-in":
                raise
            logging.getLogger("mstt.worlds").warning("%s", e)


register_all()
