"""A name -> entry registry whose entries are imported on first use (``"package.module:ATTR"``).

The world registry (``sim_client.worlds``) and the method registry (``planner_server.methods``) are
two of these, so adding a world or a method is one line in a table and listing them imports nothing.
Installed packages add entries through an entry-point group (``mstt.worlds``, ``mstt.methods``):
read once, on first use, with ``importlib.metadata``; the plug-in's module is imported only when its
entry is asked for. A plug-in never replaces a built-in entry (it is skipped with a warning).
"""
from __future__ import annotations

import importlib
import logging
from typing import Any, Dict, Generic, List, Optional, TypeVar

T = TypeVar("T")
log = logging.getLogger("mstt.registry")


class Registry(Generic[T]):
    def __init__(self, kind: str, entries: Dict[str, str], group: Optional[str] = None):
        self.kind = kind
        self.group = group                       # the entry-point group plug-ins use (None: none)
        self._entries: Dict[str, str] = dict(entries)
        self._loaded: Dict[str, T] = {}
        self._origin: Dict[str, str] = {}        # plug-in name -> its distribution
        self._scanned = group is None

    def _scan(self) -> None:
        """Read the entry-point group once (installed plug-ins)."""
        if self._scanned:
            return
        self._scanned = True
        try:
            from importlib.metadata import entry_points

            eps = entry_points(group=self.group)
        except Exception as e:                   # a broken environment must not break the built-ins
            log.warning("could not read the %s plug-ins (entry points %r): %s", self.kind, self.group, e)
            return
        for ep in sorted(eps, key=lambda e: e.name):
            dist = getattr(getattr(ep, "dist", None), "name", None) or "an installed package"
            if ep.name in self._entries:
                if self._origin.get(ep.name) != dist:
                    log.warning("%s plug-in %r from %s skipped: the name is taken", self.kind, ep.name, dist)
                continue
            self._entries[ep.name] = ep.value
            self._origin[ep.name] = dist

    def names(self) -> List[str]:
        self._scan()
        return list(self._entries)

    def origin(self, name: str) -> str:
        """Where an entry comes from: ``"built-in"`` or the plug-in's distribution."""
        self._scan()
        return self._origin.get(name, "built-in")

    def add(self, name: str, entry: Any) -> None:
        """``entry``: ``"package.module:ATTR"`` or the entry object itself."""
        self._scan()
        if isinstance(entry, str):
            self._entries[name] = entry
            self._loaded.pop(name, None)
        else:
            self._entries[name] = f"<object {name}>"
            self._loaded[name] = entry

    def remove(self, name: str) -> None:
        self._entries.pop(name, None)
        self._loaded.pop(name, None)
        self._origin.pop(name, None)

    def get(self, name: str) -> T:
        self._scan()
        if name not in self._entries:
            raise ValueError(f"unknown {self.kind} {name!r}; known: {', '.join(self._entries)}")
        if name not in self._loaded:
            mod, _, attr = self._entries[name].partition(":")
            try:
                self._loaded[name] = getattr(importlib.import_module(mod), attr)
            except (ImportError, AttributeError) as e:
                if name in self._origin:
                    raise ImportError(f"{self.kind} plug-in {name!r} from {self._origin[name]} "
                                      f"({self._entries[name]}) cannot be loaded: {e}") from e
                raise
        return self._loaded[name]
