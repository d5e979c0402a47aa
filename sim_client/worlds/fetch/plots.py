"""Pictures of FetchReach: three views (x-y, x-z, y-z) of the workspace, box, demo and paths."""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from sim_client.plots import _plt, save_figure
from sim_client.worlds.fetch.env import (BOX_HALF, BOX_LOW, GOAL, GOAL_RADIUS, START, WORKSPACE_HIGH,
                                         WORKSPACE_LOW, count_entries, in_box, in_workspace)
from sim_client.worlds.fetch.spec import SPEC as FETCH

VIEWS = ((0, 1), (0, 2), (1, 2))        # x-y (top), x-z (side), y-z (front)
AXIS_NAMES = "xyz"


def fetch_figure(figsize=(14, 4.6)):
    """A figure with the three views' axes, for :func:`draw_fetch_scene`."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=figsize)
    return fig, axes


def _draw_frame(axes, box: bool = True, box_alpha: float = 0.35) -> None:
    from matplotlib.patches import Circle, Rectangle

    for ax, (i, j) in zip(axes, VIEWS):
        lo, hi = WORKSPACE_LOW, WORKSPACE_HIGH
        ax.add_patch(Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], fill=False, ls="--",
                               lw=1.0, color="#7f8c8d", zorder=1))
        if box:
            ax.add_patch(Rectangle((BOX_LOW[i], BOX_LOW[j]), 2 * BOX_HALF[i], 2 * BOX_HALF[j],
                                   color="#c0392b", alpha=box_alpha, zorder=2))
            ax.add_patch(Rectangle((BOX_LOW[i], BOX_LOW[j]), 2 * BOX_HALF[i], 2 * BOX_HALF[j],
                                   fill=False, color="#c0392b", lw=1.2, zorder=2))
        ax.plot(START[i], START[j], "o", color="#27ae60", ms=8, zorder=6)
        ax.plot(GOAL[i], GOAL[j], "o", color="#e74c3c", ms=8, zorder=6)
        ax.add_patch(Circle((GOAL[i], GOAL[j]), GOAL_RADIUS, fill=False, ls="--", color="#e74c3c", zorder=6))
        ax.set_xlim(FETCH.bounds_low[i], FETCH.bounds_high[i])
        ax.set_ylim(FETCH.bounds_low[j], FETCH.bounds_high[j])
        ax.set_aspect("equal")
        ax.set_xlabel(AXIS_NAMES[i])
        ax.set_ylabel(AXIS_NAMES[j])


def draw_fetch_scene(axes, demo=None, paths: Sequence = (), labels: Optional[Sequence[str]] = None,
                     box: bool = True, colors: Optional[Sequence[str]] = None, box_alpha: float = 0.35):
    """Draw the workspace (dashed), the box (red), start (green), goal (red, with its radius),
    the demo (black, dashed) and executed paths (each (T, >=3); a path that enters the box is
    drawn with a red end marker) on three axes: x-y, x-z, y-z. Returns the axes."""
    axes = list(axes)
    if len(axes) != 3:
        raise ValueError(f"draw_fetch_scene needs 3 axes (x-y, x-z, y-z), got {len(axes)}")
    _draw_frame(axes, box=box, box_alpha=box_alpha)
    cmap = _plt().get_cmap("tab10")
    for k, p in enumerate(paths):
        p = np.asarray(p, dtype=np.float64)[:, :3]
        c = colors[k] if colors is not None else cmap(k % 10)
        lab = labels[k] if labels is not None and k < len(labels) else None
        entered = box and in_box(p).any()
        for n, (ax, (i, j)) in enumerate(zip(axes, VIEWS)):
            ax.plot(p[:, i], p[:, j], "-", color=c, lw=1.2, alpha=0.85, zorder=4,
                    label=lab if n == 0 else None)
            ax.plot(p[-1, i], p[-1, j], "x" if entered else ".", color="#c0392b" if entered else c,
                    ms=7, zorder=5)
    if demo is not None:
        d = np.asarray(demo, dtype=np.float64)[:, :3]
        for n, (ax, (i, j)) in enumerate(zip(axes, VIEWS)):
            ax.plot(d[:, i], d[:, j], "--", color="black", lw=1.4, zorder=5, label="demo" if n == 0 else None)
            ax.plot(d[:, i], d[:, j], ".", color="black", ms=3, zorder=5)
    if demo is not None or (labels and len(paths)):
        axes[0].legend(fontsize=7, loc="upper left")
    return axes


def dataset_counts(observations) -> dict:
    """Counts over dataset positions: in the box region, in the workspace, near start and goal."""
    p = np.asarray(observations, dtype=np.float64)[:, :3]
    return {"n_points": int(len(p)),
            "frac_in_box_region": round(float(in_box(p).mean()), 5),
            "frac_in_workspace": round(float(in_workspace(p).mean()), 5),
            "frac_in_workspace_tol_0.02": round(float(in_workspace(p, 0.02).mean()), 5),
            "frac_near_goal": round(float((np.linalg.norm(p - GOAL, axis=1) <= GOAL_RADIUS).mean()), 5),
            "frac_near_start": round(float((np.linalg.norm(p - START, axis=1) <= GOAL_RADIUS).mean()), 5),
            "box_entries": count_entries(p),
            "low": p.min(0).round(4).tolist(), "high": p.max(0).round(4).tolist()}


def show_fetch_data(observations, out_png, title: str = "") -> dict:
    """Three views (x-y, x-z, y-z) of the dataset's gripper positions as 2-D histograms with
    the box and the workspace drawn; writes ``out_png`` and returns :func:`dataset_counts`."""
    _plt()
    from matplotlib.colors import LogNorm

    p = np.asarray(observations, dtype=np.float64)[:, :3]
    counts = dataset_counts(p)
    fig, axes = fetch_figure()
    for ax, (i, j) in zip(axes, VIEWS):
        ax.hist2d(p[:, i], p[:, j], bins=[np.linspace(FETCH.bounds_low[i], FETCH.bounds_high[i], 90),
                                          np.linspace(FETCH.bounds_low[j], FETCH.bounds_high[j], 90)],
                  norm=LogNorm(), cmap="Blues", rasterized=True)
    draw_fetch_scene(axes, box=True, box_alpha=0.06)
    fig.suptitle(title or (f"{len(p) - 1} steps; in box region {100 * counts['frac_in_box_region']:.1f}%, "
                           f"in workspace {100 * counts['frac_in_workspace']:.1f}%, "
                           f"{counts['box_entries']} box entries"), fontsize=10)
    fig.tight_layout()
    save_figure(fig, out_png, dpi=110)
    return counts


def plot_target(target: str, demo: np.ndarray, episodes, out, n_paths: int = 20) -> None:
    """Three views of the workspace with the box, the demo and the executed paths."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.5))
    draw_fetch_scene(axes, demo=demo, paths=[e["states"][:, :3] for e in episodes[:n_paths]])
    goal = np.mean([e["goal"] for e in episodes]) * 100
    fig.suptitle(f"FetchReach {target}: goal {goal:.0f}% over {len(episodes)} episodes")
    fig.tight_layout()
    save_figure(fig, out, dpi=110)


def show_data(observations, out) -> dict:
    """``sim-client show-data``: three views of the dataset with its counts."""
    return show_fetch_data(observations, out)
