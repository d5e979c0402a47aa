"""Pictures of a maze world: the map with its walls and a target's blocked cells, datasets, demos,
options and executed paths; per-route counts of a dataset's pieces (route cells from the map)."""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Mapping, Optional

import numpy as np

from sim_client.plots import _plt, save_figure
from sim_client.worlds.maze.layout import GOAL_RADIUS, MazeLayout, cell_of


def draw_maze(ax, layout: MazeLayout, variant: str = "Source", blocked_color: str = "#c0392b") -> None:
    from matplotlib.patches import Circle, Rectangle

    for (x, y) in layout.wall_cells("Source"):
        ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, color="#444444"))
    for (x, y) in layout.blocked(variant):
        ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, color=blocked_color, alpha=0.85))
    for s in layout.starts:
        ax.plot(*s, "o", color="#27ae60", ms=10, zorder=5)
    ax.plot(*layout.goal, "o", color="#e74c3c", ms=10, zorder=5)
    ax.add_patch(Circle(layout.goal, GOAL_RADIUS, fill=False, ls="--", color="#e74c3c"))
    ax.set_xlim(-0.5, layout.n_cols - 0.5)
    ax.set_ylim(-0.5, layout.n_rows - 0.5)
    ax.set_aspect("equal")
    ax.set_xticks(range(layout.n_cols))
    ax.set_yticks(range(layout.n_rows))


def route_labels(layout: MazeLayout, names: Optional[Mapping[str, str]] = None) -> Dict[str, tuple]:
    """Route name -> its own cells (``MazeLayout.route_cells``; a route is named by its target, or
    by ``names[target]``)."""
    names = names or {}
    return {names.get(t, t): cells for t, cells in layout.route_cells().items() if cells}


def route_coverage(layout: MazeLayout, xy: np.ndarray, horizon: int = 32,
                   names: Optional[Mapping[str, str]] = None) -> Dict[str, int]:
    """How many non-overlapping H-step sub-trajectories pass through each route's own cells."""
    n = (len(xy) // horizon) * horizon
    cells = cell_of(xy[:n]).reshape(-1, horizon, 2)
    counts = {}
    for route, rc in route_labels(layout, names).items():
        hit = np.zeros(len(cells), bool)
        for c in rc:
            hit |= (cells == np.asarray(c)).all(-1).any(-1)
        counts[route] = int(hit.sum())
    counts["total"] = int(len(cells))
    return counts


def _groups(cells) -> List[list]:
    """Cells -> groups of 4-connected cells (in order of first appearance)."""
    left, out = list(dict.fromkeys(tuple(c) for c in cells)), []
    while left:
        group, todo = [], [left.pop(0)]
        while todo:
            c = todo.pop()
            group.append(c)
            for n in [x for x in left if abs(x[0] - c[0]) + abs(x[1] - c[1]) == 1]:
                left.remove(n)
                todo.append(n)
        out.append(group)
    return out


def _figsize(layout: MazeLayout):
    return (7, 5.6) if layout.n_cols <= 8 else (min(12.0, 0.75 * layout.n_cols + 1), min(9.0, 0.75 * layout.n_rows + 0.6))


def show_maze_data(layout: MazeLayout, observations: np.ndarray, out: Path, horizon: int = 32, title: str = "",
                   names: Optional[Mapping[str, str]] = None) -> Dict[str, int]:
    plt = _plt()
    xy = observations[:, :2]
    counts = route_coverage(layout, xy, horizon, names)
    fig, ax = plt.subplots(figsize=_figsize(layout))
    draw_maze(ax, layout)
    step = max(1, len(xy) // 60000)
    ax.scatter(xy[::step, 0], xy[::step, 1], s=0.3, alpha=0.25, color="#2980b9", rasterized=True)
    for route, rc in route_labels(layout, names).items():
        for group in _groups(rc):               # one label per stretch of the route's own cells
            tx, ty = np.mean(np.asarray(group, dtype=float), axis=0)
            ax.text(tx, ty, f"{route}\n{counts[route]}", ha="center", va="center", fontsize=10,
                    color="white", bbox=dict(boxstyle="round", fc="#2c3e50", alpha=0.8))
    per = ", ".join(f"{r} {counts[r]}" for r in counts if r != "total")
    ax.set_title(title or f"{len(xy) - 1} steps; {horizon}-step sub-trajectories per route "
                          f"({per} of {counts['total']})", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out, dpi=120)
    return counts


def plot_target(layout: MazeLayout, title: str, target: str, demo: np.ndarray, episodes: List[dict], out: Path,
                n_paths: int = 20) -> None:
    """The maze of ``target``, the demo, executed paths (goal / no goal) and episode 1's chosen options."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=_figsize(layout))
    draw_maze(ax, layout, target)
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
    ax.set_title(f"{title} {target}: goal {goal:.0f}% over {len(episodes)} episodes", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out, dpi=110)


def show_data(layout: MazeLayout, horizon: int, names, observations: np.ndarray, out: Path) -> dict:
    """``sim-client show-data``: the dataset drawn over the maze, with sub-trajectory counts per route."""
    return {"route_coverage": show_maze_data(layout, observations, out, horizon=horizon, names=names)}
