"""One override mechanism for every command: ``--set section.field=VALUE``.

``VALUE`` is read as JSON when it parses (``3``, ``0.5``, ``true``, ``[0.8, 1.0]``, ``"x"``) and as a
plain string otherwise. Pure Python: the training CLI and ``sim-client eval`` share it.
"""
from __future__ import annotations

import json
from typing import Any, Dict, Iterable, Mapping, Optional


class OverrideError(ValueError):
    pass


def parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:
        return text


def parse_overrides(items: Optional[Iterable[str]]) -> Dict[str, Any]:
    """``["critic.steps=2000", ...]`` -> ``{"critic.steps": 2000, ...}`` (later items win)."""
    out: Dict[str, Any] = {}
    for item in items or ():
        key, sep, val = str(item).partition("=")
        key = key.strip()
        if not sep or not key or "." not in key:
            raise OverrideError(f"--set wants SECTION.FIELD=VALUE (e.g. critic.steps=2000), got {item!r}")
        out[key] = parse_value(val)
    return out


def apply_overrides(config: Dict[str, Any], overrides: Mapping[str, Any], what: str = "config") -> Dict[str, Any]:
    """A copy of the nested dict ``config`` with dotted ``overrides`` applied; every key must exist.

    Values keep the type of the field they replace where that is unambiguous (an int field given
    ``2.0`` stays an int; a float field given ``2`` becomes ``2.0``); anything else must match.
    """
    out = json.loads(json.dumps(config))
    for key, val in overrides.items():
        parts = key.split(".")
        node = out
        for i, p in enumerate(parts[:-1]):
            if not isinstance(node, dict) or p not in node or not isinstance(node[p], dict):
                sections = sorted(k for k, v in node.items() if isinstance(v, dict)) if isinstance(node, dict) else []
                raise OverrideError(f"unknown {what} section {'.'.join(parts[:i + 1])!r} in {key!r}; "
                                    f"sections: {', '.join(sections) or '(none)'}")
            node = node[p]
        leaf = parts[-1]
        if leaf not in node or isinstance(node[leaf], dict):
            fields = sorted(k for k, v in node.items() if not isinstance(v, dict))
            raise OverrideError(f"unknown {what} field {key!r}; fields of {'.'.join(parts[:-1])}: {', '.join(fields)}")
        node[leaf] = _coerce(node[leaf], val, key)
    return out


def _coerce(cur: Any, val: Any, key: str) -> Any:
    if isinstance(cur, bool):
        if isinstance(val, bool):
            return val
    elif isinstance(cur, int):
        if isinstance(val, (int, float)) and not isinstance(val, bool) and float(val).is_integer():
            return int(val)
    elif isinstance(cur, float):
        if isinstance(val, (int, float)) and not isinstance(val, bool):
            return float(val)
    elif isinstance(cur, str):
        return val if isinstance(val, str) else json.dumps(val)
    elif isinstance(cur, list):
        if isinstance(val, list):
            return val
    elif cur is None:
        return val
    raise OverrideError(f"{key}: expected a value like {json.dumps(cur)}, got {json.dumps(val)}")


# the test-time settings a request can carry over the wire (``shared.protocol``'s plan request)
PER_REQUEST_PLAN_FIELDS = ("n_candidates",)


def plan_overrides(items: Optional[Iterable[str]]) -> Dict[str, Any]:
    """``--set plan.FIELD=VALUE`` items -> ``{FIELD: VALUE}``, the plan overrides of a loaded planner
    (test-time settings only: any other section is refused, naming ``mstt-train --set``)."""
    over: Dict[str, Any] = {}
    for key, val in parse_overrides(items).items():
        section, _, field = key.partition(".")
        if section != "plan" or "." in field:
            raise OverrideError(f"--set {key}: only test-time settings (plan.FIELD) can change at evaluation; "
                                f"retrain with 'mstt-train --set {key}=...' for the others")
        over[field] = val
    return over
