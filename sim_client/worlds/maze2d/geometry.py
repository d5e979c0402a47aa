"""Maze2D's geometry as plain data (``World.geometry``; the schema is ``sim_client/worlds/base.py``'s):
the wall cells, the cells a target blocks, start, goal and its radius, all in the maze frame."""
from __future__ import annotations

from sim_client.worlds.maze2d.env import BLOCKED, N_COLS, N_ROWS, START, check_variant, wall_cells
from sim_client.worlds.maze2d.spec import SPEC


def _cell(x: int, y: int, role: str) -> dict:
    return {"kind": "box", "role": role, "low": [x - 0.5, y - 0.5], "high": [x + 0.5, y + 0.5]}


def geometry(variant: str = "Source") -> dict:
    check_variant(variant)
    shapes = [_cell(x, y, "wall") for x, y in wall_cells("Source")]
    shapes += [_cell(x, y, "blocked") for x, y in BLOCKED[variant]]
    return {
        "dims": ["x", "y"],
        "position": {"from": "state", "index": list(range(*SPEC.skill_slice))},
        "demo": "positions",
        "views": [{"name": "top", "title": "maze (x, y)", "axes": [0, 1],
                   "bounds": [-0.5, -0.5, N_COLS - 0.5, N_ROWS - 0.5]}],
        "shapes": shapes,
        "start": [float(v) for v in START],
        "goal": list(SPEC.goal),
        "goal_radius": SPEC.goal_radius,
        "draw_low": list(SPEC.bounds_low),
        "draw_high": list(SPEC.bounds_high),
    }
