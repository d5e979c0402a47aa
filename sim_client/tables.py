"""The evaluation tables: a world's table for one method (its columns, the Steps floor where it
has one, the paper's figures beside), the mean over targets, and the paper's comparison of
methods (Tables 1 and 2). Text only: no planner, no simulator."""
from __future__ import annotations

from typing import Dict

import numpy as np

from sim_client.worlds import get_world


def _cell(col, r: dict) -> str:
    if col.kind == "percent":
        return f"{r[col.key] * 100:.0f}%"
    return f"{r[col.key + '_mean']:.2f}±{r[col.key + '_std']:.2f}"


def format_table(env: str, results: Dict[str, dict], method: str = "mstt") -> str:
    """The world's table (its columns, the Steps floor where it has one) with the paper's figures beside."""
    world = get_world(env)
    cols = world.columns
    widths = [18 if c.kind == "mean_std" else 8 for c in cols]
    paper = world.paper.get(method, {})
    hdr = f"{'target':<8}" + "".join(f"{c.title:>{w}}" for c, w in zip(cols, widths))
    if world.floors:
        hdr += f"{'floor':>7}"
    hdr += f"   | paper {method.upper()}: " + " / ".join(c.title for c in cols)
    lines = [hdr, "-" * len(hdr)]
    for t, r in results.items():
        row = f"{t:<8}" + "".join(f"{_cell(c, r):>{w}}" for c, w in zip(cols, widths))
        if world.floors:
            row += f"{world.floors.get(t, '-'):>7}"
        p = paper.get(t, {})
        row += "   | " + " / ".join(p.get(c.title, "-") for c in cols)
        lines.append(row)
    return "\n".join(lines)


def average(results: Dict[str, dict]) -> dict:
    """The mean over targets of every per-target mean and rate (the paper's "Average" column)."""
    keys = [k for k, v in next(iter(results.values())).items()
            if isinstance(v, float) and (k.endswith("_mean") or k.endswith("_rate"))]
    out = {k: float(np.mean([r[k] for r in results.values()])) for k in keys}
    out.update({k[:-5] + "_std": float("nan") for k in keys if k.endswith("_mean")})
    return out


def format_comparison(env: str, by_method: Dict[str, Dict[str, dict]]) -> str:
    """The paper's comparison (Tables 1 and 2): one block per target and the average, a row per
    method, each cell ours with the paper's figure in brackets."""
    world = get_world(env)
    cols = world.columns
    targets = list(next(iter(by_method.values())))
    lines = []
    for t in targets + (["Average"] if len(targets) > 1 else []):
        hdr = f"{world.name} {t:<10}" + "".join(f"{c.title:>30}" for c in cols)
        lines += [hdr, "-" * len(hdr)]
        for m, res in by_method.items():
            r = average(res) if t == "Average" else res[t]
            paper = world.paper.get(m, {}).get(t, {})
            cells = []
            for c in cols:
                ours = _cell(c, r).replace("±nan", "")
                cells.append(f"{ours} ({paper.get(c.title, '-')})")
            lines.append(f"{m:<{len(world.name) + 11}}" + "".join(f"{x:>30}" for x in cells))
        lines.append("")
    lines.append("each cell: measured here (the paper's figure)")
    return "\n".join(lines)
