"""Pictures: the maze with its walls, datasets, demos, options and executed paths (matplotlib, Agg)."""
from __future__ import annotations

from pathlib import Path
from typing import Dict

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, out, dpi: int = 120) -> Path:
    """Write a figure to ``out`` (parents created) and close it."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    _plt().close(fig)
    return out


def draw_maze(ax, variant: str = "Source", blocked_color: str = "#c0392b") -> None:
    from matplotlib.patches import Rectangle

    from sim_client.worlds.maze2d import BLOCKED, wall_cells

    for (x, y) in wall_cells("Source"):
        ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, color="#444444"))
    for (x, y) in BLOCKED[variant]:
        ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, color=blocked_color, alpha=0.85))
    ax.plot(1, 1, "o", color="#27ae60", ms=10, zorder=5)
    ax.plot(4, 4, "o", color="#e74c3c", ms=10, zorder=5)
    ax.add_patch(plt_circle((4, 4), 0.5))
    ax.set_xlim(-0.5, 6.5)
    ax.set_ylim(-0.5, 5.5)
    ax.set_aspect("equal")
    ax.set_xticks(range(7))
    ax.set_yticks(range(6))


def plt_circle(c, r):
    from matplotlib.patches import Circle

    return Circle(c, r, fill=False, ls="--", color="#e74c3c")


def route_coverage(xy: np.ndarray, horizon: int = 32) -> Dict[str, int]:
    """How many non-overlapping H-step sub-trajectories pass through each route's own cells."""
    from sim_client.worlds.maze2d import ROUTE_CELLS, cell_of

    n = (len(xy) // horizon) * horizon
    cells = cell_of(xy[:n]).reshape(-1, horizon, 2)
    counts = {}
    for route, rc in ROUTE_CELLS.items():
        hit = np.zeros(len(cells), bool)
        for c in rc:
            hit |= (cells == np.asarray(c)).all(-1).any(-1)
        counts[route] = int(hit.sum())
    counts["total"] = int(len(cells))
    return counts


def show_maze_data(observations: np.ndarray, out: Path, horizon: int = 32, title: str = "") -> Dict[str, int]:
    plt = _plt()
    xy = observations[:, :2]
    counts = route_coverage(xy, horizon)
    fig, ax = plt.subplots(figsize=(7, 5.6))
    draw_maze(ax)
    step = max(1, len(xy) // 60000)
    ax.scatter(xy[::step, 0], xy[::step, 1], s=0.3, alpha=0.25, color="#2980b9", rasterized=True)
    for route, (tx, ty) in {"A": (1, 2.5), "B": (3, 2.5), "C": (5, 2.5)}.items():
        ax.text(tx, ty, f"{route}\n{counts[route]}", ha="center", va="center", fontsize=10,
                color="white", bbox=dict(boxstyle="round", fc="#2c3e50", alpha=0.8))
    ax.set_title(title or f"{len(xy) - 1} steps; {horizon}-step sub-trajectories per route "
                          f"(A {counts['A']}, B {counts['B']}, C {counts['C']} of {counts['total']})", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out, dpi=120)
    return counts
