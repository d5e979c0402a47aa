"""VisualNav's geometry as plain data (``World.geometry``; the schema is ``sim_client/worlds/base.py``'s):
the floor plan (rooms, doorways), the furniture and the Target's blocker, start, goal and its radius,
on MiniWorld's floor plane (x, z). A demo is drawn as a path on the plan; the world turns it into the
frames seen along it (``demo.demo_from_path``)."""
from __future__ import annotations

from sim_client.worlds.visualnav import layout as L


def _rect(x0, x1, z0, z1, role, label=None) -> dict:
    shape = {"kind": "box", "role": role, "low": [x0, z0], "high": [x1, z1]}
    if label:
        shape["label"] = label
    return shape


def geometry(variant: str = "Source") -> dict:
    blockers = L.BLOCKERS.get(variant, ())
    shapes = [_rect(*rect, "room", f"room {name}") for name, (rect, _, _) in L.ROOMS.items()]
    shapes += [_rect(*L.door_rect(d, extend=0.0), "door") for d in L.DOORS]
    for b in L.boxes(variant):          # validates the variant
        sx, _, sz = b.size
        shapes.append(_rect(b.pos[0] - sx / 2, b.pos[0] + sx / 2, b.pos[1] - sz / 2, b.pos[1] + sz / 2,
                            "blocked" if b in blockers else "box", b.name))
    x0, x1, z0, z1 = L.EXTENT
    return {
        "dims": ["x", "z"],
        "position": {"from": "info", "key": "pos"},
        "demo": "path",
        "views": [{"name": "top", "title": "floor plan (x, z)", "axes": [0, 1], "bounds": [x0, z0, x1, z1]}],
        "shapes": shapes,
        "start": list(L.START),
        "goal": list(L.GOAL),
        "goal_radius": L.GOAL_RADIUS,
        "draw_low": [x0, z0],
        "draw_high": [x1, z1],
    }
