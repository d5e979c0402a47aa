"""Pictures of Maze2D: the maze with its walls, datasets, demos, options and executed paths."""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List

import numpy as np

from sim_client.plots import _plt, save_figure
from sim_client.worlds.maze2d.env import BLOCKED, ROUTE_CELLS, cell_of, wall_cells


def draw_maze(ax, variant: str = "Source", blocked_color: str = "#c0392b") -> None:
    from matplotlib.patches import Rectangle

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


def plot_target(target: str, demo: np.ndarray, episodes: List[dict], out: Path, n_paths: int = 20) -> None:
    """The maze of ``target``, the demo, executed paths (goal / no goal) and episode 1's chosen options."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 5.6))
    draw_maze(ax, target)
    for e in episodes[:n_paths]:
        c = "#2980b9" if e["goal"] else "#8e44ad"
        ax.plot(e["states"][:, 0], e["states"][:, 1], color=c, lw=0.8, alpha=0.6)
    for o in episodes[0]["options"]:
        ax.plot(o[:, 0], o[:, 1], color="#f39c12", lw=2.0, alpha=0.9)
    ax.plot(demo[:, 0], demo[:, 1], "--", color="#27ae60", lw=2.0, label="demo")
    ax.plot([], [], color="#2980b9", label="executed (goal)")
    ax.plot([], [], color="#8e44ad", label="executed (no goal)")
    ax.plot([], [], color="#f39c12", lw=2, label="chosen options (episode 1)")
    ax.legend(loc="lower right", fontsize=7)
    goal = np.mean([e["goal"] for e in episodes]) * 100
    ax.set_title(f"Maze2D {target}: goal {goal:.0f}% over {len(episodes)} episodes", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out, dpi=110)


def show_data(observations: np.ndarray, out: Path) -> dict:
    """``sim-client show-data``: the dataset drawn over the maze, with sub-trajectory counts per route."""
    from sim_client.worlds.maze2d.spec import SPEC

    return {"route_coverage": show_maze_data(observations, out, horizon=SPEC.horizon)}
