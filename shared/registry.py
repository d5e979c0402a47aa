"""A name -> entry registry whose entries are imported on first use (``"package.module:ATTR"``).

The world registry (``sim_client.worlds``) and the method registry (``planner_server.methods``) are
two of these, so adding a world or a method is one line in a table and listing them imports nothing.
"""
from __future__ import annotations

import importlib
from typing import Any, Dict, Generic, List, TypeVar

T = TypeVar("T")


class Registry(Generic[T]):
    def __init__(self, kind: str, entries: Dict[str, str]):
        self.kind = kind
        self._entries: Dict[str, str] = dict(entries)
        self._loaded: Dict[str, T] = {}

    def names(self) -> List[str]:
        return list(self._entries)

    def add(self, name: str, entry: Any) -> None:
        """``entry``: ``"package.module:ATTR"`` or the entry object itself."""
        if isinstance(entry, str):
            self._entries[name] = entry
            self._loaded.pop(name, None)
        else:
            self._entries[name] = f"<object {name}>"
            self._loaded[name] = entry

    def remove(self, name: str) -> None:
        self._entries.pop(name, None)
        self._loaded.pop(name, None)

    def get(self, name: str) -> T:
        if name not in self._entries:
            raise ValueError(f"unknown {self.kind} {name!r}; known: {', '.join(self._entries)}")
        if name not in self._loaded:
            mod, _, attr = self._entries[name].partition(":")
            self._loaded[name] = getattr(importlib.import_module(mod), attr)
        return self._loaded[name]
