"""FetchReach's geometry as plain data (``World.geometry``; the schema is ``sim_client/worlds/base.py``'s):
the table (read from FetchReach's own model file, not copied), the forbidden box of the Target, the
workspace, start, goal and its radius, in a top view (x, y) and a side view (x, z)."""
from __future__ import annotations

import functools
import importlib.util
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Optional

from sim_client.worlds.fetch.env import (BOX_HIGH, BOX_LOW, GOAL, GOAL_RADIUS, START, WORKSPACE_HIGH, WORKSPACE_LOW,
                                         check_variant)
from sim_client.worlds.fetch.spec import SPEC

MODEL_FILE = ("envs", "assets", "fetch", "reach.xml")     # inside the gymnasium_robotics package
TABLE_BODY = "table0"


@functools.lru_cache(maxsize=1)
def table_box() -> Optional[tuple]:
    """(low, high) of the table from FetchReach's model file (its ``table0`` body and box geom), read
    as XML without importing the simulator; None when the file cannot be found."""
    found = importlib.util.find_spec("gymnasium_robotics")
    if found is None or not found.submodule_search_locations:
        return None
    path = Path(list(found.submodule_search_locations)[0]).joinpath(*MODEL_FILE)
    if not path.is_file():
        return None
    for body in ET.parse(path).getroot().iter("body"):
        if body.get("name") == TABLE_BODY:
            geom = body.find("geom")
            if geom is None or geom.get("type") != "box":
                return None
            pos = [float(v) for v in body.get("pos", "0 0 0").split()]
            half = [float(v) for v in geom.get("size").split()]
            return [p - h for p, h in zip(pos, half)], [p + h for p, h in zip(pos, half)]
    return None


def geometry(variant: str = "Source") -> dict:
    check_variant(variant)
    lo, hi = SPEC.bounds_low, SPEC.bounds_high
    shapes = []
    table = table_box()
    if table is not None:
        shapes.append({"kind": "box", "role": "table", "low": table[0], "high": table[1], "label": "table"})
    shapes.append({"kind": "box", "role": "workspace", "low": WORKSPACE_LOW.tolist(), "high": WORKSPACE_HIGH.tolist()})
    if variant == "Target":
        shapes.append({"kind": "box", "role": "forbidden", "low": BOX_LOW.tolist(), "high": BOX_HIGH.tolist(),
                       "label": "forbidden box"})
    return {
        "dims": ["x", "y", "z"],
        "position": {"from": "state", "index": list(range(*SPEC.skill_slice))},
        "demo": "positions",
        "views": [{"name": "top", "title": "top view (x, y)", "axes": [0, 1], "bounds": [lo[0], lo[1], hi[0], hi[1]]},
                  {"name": "side", "title": "side view (x, z)", "axes": [0, 2], "bounds": [lo[0], lo[2], hi[0], hi[2]]}],
        "shapes": shapes,
        "start": START.tolist(),
        "goal": GOAL.tolist(),
        "goal_radius": GOAL_RADIUS,
        "draw_low": list(lo),
        "draw_high": list(hi),
    }
