"""A maze world's geometry as plain data (``World.geometry``; the schema is in
``sim_client/worlds/base.py``): the wall cells, the cells a target blocks, start, goal and its
radius, all in the maze frame and all from the layout."""
from __future__ import annotations

from shared.specs import WorldSpec
from sim_client.worlds.maze.layout import MazeLayout


def _cell(x: int, y: int, role: str) -> dict:
    return {"kind": "box", "role": role, "low": [x - 0.5, y - 0.5], "high": [x + 0.5, y + 0.5]}


def geometry(layout: MazeLayout, spec: WorldSpec, variant: str = "Source") -> dict:
    layout.check_variant(variant)
    shapes = [_cell(x, y, "wall") for x, y in layout.wall_cells("Source")]
    shapes += [_cell(x, y, "blocked") for x, y in layout.blocked(variant)]
    return {
        "dims": ["x", "y"],
        "position": {"from": "state", "index": list(range(*spec.skill_slice))},
        "demo": "positions",
        "views": [{"name": "top", "title": "maze (x, y)", "axes": [0, 1],
                   "bounds": [-0.5, -0.5, layout.n_cols - 0.5, layout.n_rows - 0.5]}],
        "shapes": shapes,
        "start": [float(v) for v in layout.starts[0]],
        "goal": list(spec.goal),
        "goal_radius": spec.goal_radius,
        "draw_low": list(spec.bounds_low),
        "draw_high": list(spec.bounds_high),
    }
