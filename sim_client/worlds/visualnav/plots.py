"""Top-down map of VisualNav with the demonstrated route and executed trajectories."""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from sim_client.worlds.visualnav import layout as L


def draw_floor(ax, variant: str) -> None:
    from matplotlib.patches import Circle, Rectangle

    ax.set_facecolor("#3a3a3a")
    colours = {"A": "#e8d8c8", "B": "#d8c8a8", "C": "#d0e8c8", "D": "#d8d8e0"}
    for name, ((x0, x1, z0, z1), _, _) in L.ROOMS.items():
        ax.add_patch(Rectangle((x0, z0), x1 - x0, z1 - z0, color=colours[name], zorder=0))
        ax.text(x0 + 0.15, z1 - 0.45, name, fontsize=11, weight="bold", color="#555555")
    for door in L.DOORS:
        x0, x1, z0, z1 = L.door_rect(door, extend=0.0)
        ax.add_patch(Rectangle((x0, z0), x1 - x0, z1 - z0, color="#eeeeee", zorder=0))
    for b in L.boxes(variant):
        sx, _, sz = b.size
        blocker = b in L.BLOCKERS.get(variant, ())
        ax.add_patch(Rectangle((b.pos[0] - sx / 2, b.pos[1] - sz / 2), sx, sz,
                               color="#c0392b" if blocker else "#8e7f6f", zorder=1))
    ax.add_patch(Circle(L.GOAL, L.GOAL_RADIUS, fill=False, ec="#27ae60", lw=2, zorder=3))
    ax.plot(*L.START, "o", color="#2c3e50", ms=7, zorder=4)
    ax.set_xlim(-0.2, 9.2)
    ax.set_ylim(-0.2, 9.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")


def plot_target(target: str, demo_path: Optional[np.ndarray], episodes: Sequence[dict], out_png,
                n_paths: int = 20, title: str = "") -> Path:
    """``episodes`` carry ``positions`` (T, 2) and ``goal``; ``demo_path`` (T, 2) the demo's poses."""
    from sim_client.plots import _plt, save_figure

    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.2, 5.2))
    draw_floor(ax, target)
    for ep in list(episodes)[:n_paths]:
        p = np.asarray(ep["info"]["pos"] if "info" in ep else ep["positions"])
        ax.plot(p[:, 0], p[:, 1], "-", lw=1.0, alpha=0.6, color="#2980b9" if ep.get("goal") else "#e67e22", zorder=2)
    if demo_path is not None:
        ax.plot(demo_path[:, 0], demo_path[:, 1], "--", lw=2.2, color="#111111", zorder=3, label="demo route")
        ax.legend(loc="lower center", fontsize=8)
    n = len(episodes)
    g = sum(bool(e.get("goal")) for e in episodes)
    ax.set_title(title or f"VisualNav {target}: {g}/{n} reached the goal")
    fig.tight_layout()
    return save_figure(fig, Path(out_png))


def show_data(poses: np.ndarray, out_png) -> dict:
    """The collected positions over the Source map; counts of doorway crossings."""
    from sim_client.plots import _plt, save_figure

    poses = np.asarray(poses)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.2, 5.2))
    draw_floor(ax, "Source")
    ax.plot(poses[:, 0], poses[:, 1], "-", lw=0.4, alpha=0.5, color="#2980b9")
    rooms = [L.room_of(x, z) for x, z in poses[:, :2]]
    crossings = {}
    last = None
    for r in rooms:
        if r is None:
            continue
        if last is not None and r != last:
            key = "-".join(sorted((last, r)))
            crossings[key] = crossings.get(key, 0) + 1
        last = r
    ax.set_title(f"VisualNav Source data: {len(poses) - 1} steps")
    fig.tight_layout()
    save_figure(fig, Path(out_png))
    return {"door_crossings": crossings}
