"""Progress along the demo, as part of the decision (``plan.progress_weight``; docs/method.md,
"Demo robustness"). I/O-free.

The critic's Q says how good an option is under the mask; along a long detour its values are
nearly flat, so the argmax wanders. The demo itself says which way is forward. Each candidate is
ranked by

    score = Q + w * (1 - gamma) * (s(x) - s(state) - c * off(x)) / max_step

where ``x`` is the candidate's state where the next decision will start (``plan.replan_every``
steps ahead), ``s(p)`` the arc length of ``p``'s projection onto the demo polyline, ``off(p)`` its
distance from it, ``max_step`` the world's largest displacement per step (so the bracket counts
steps at full speed) and ``1 - gamma`` the critic's value of one step of reward; ``w =
plan.progress_weight``, ``c = plan.progress_off_weight``. ``x`` is projected only onto the
stretch of the demo an option can reach (``reach`` arc length either side of the state's own
projection), so a path that passes near itself does not make a candidate jump ahead. With a tube
radius (``plan.progress_tube``) a candidate farther than that from the demo ranks below those
inside. At the demo's end ``s`` saturates and the off term pulls toward the end point: staying at
the goal ranks first there.

The term only ranks candidates the mask already admits (Algorithm 2's feasibility is unchanged).

Shapes: ``guide`` (P, d) the demo polyline (skill units), ``points`` (N, d).
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

import numpy as np
import torch

from planner_server.components.nn import Scripted


def resample_polyline(points: np.ndarray, spacing: float) -> np.ndarray:
    """Resample a path by arc length at a constant ``spacing`` (keeps both ends)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return points[:1].copy()
    n = int(np.floor(s[-1] / spacing)) + 1
    q = np.linspace(0.0, spacing * (n - 1), n)
    if s[-1] - q[-1] > 1e-9:
        q = np.append(q, s[-1])
    return np.stack([np.interp(q, s, points[:, i]) for i in range(points.shape[1])], axis=1)


def demo_guide(demo: np.ndarray, spacing: float) -> np.ndarray:
    """The polyline the progress term projects onto: the demo resampled by arc length at
    ``spacing`` (zero-length steps dropped), float32 (P >= 2, d)."""
    demo = np.asarray(demo, dtype=np.float64)
    g = resample_polyline(demo, float(spacing)) if spacing > 0 else demo
    if len(g) < 2:
        g = np.concatenate([g, g[-1:]])
    return g.astype(np.float32)


def guide_to_goal(guide: np.ndarray, goal: np.ndarray, radius: float) -> np.ndarray:
    """The demo polyline (P, d) for a request whose goal is ``goal`` (d,): up to where the demo first
    comes within ``radius`` of the goal (else its nearest approach), then on to the goal itself, so
    the progress term leads there and not on to a demo end past it. A demo that ends at the goal (its
    last point within ``2 * radius`` of it) is returned as it is (the same object)."""
    g = np.asarray(guide, dtype=np.float32)
    q = np.asarray(goal, dtype=np.float32)
    if len(g) < 2 or np.linalg.norm(g[-1] - q) <= 2 * radius:
        return guide
    a, ab = g[:-1], g[1:] - g[:-1]
    t = np.clip(((q - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
    near = a + t[:, None] * ab                                       # each segment's point nearest q
    dist = np.linalg.norm(near - q, axis=1)
    inside = np.flatnonzero(dist <= radius)
    k = int(inside[0]) if len(inside) else int(dist.argmin())
    out = np.concatenate([g[:k + 1], near[k][None]] + ([q[None]] if dist[k] > 1e-6 else []))
    return out.astype(np.float32)


def _geometry(guide: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor,
                                             torch.Tensor, torch.Tensor]:
    """What projecting onto the polyline ``guide`` (P, d) needs of it, per segment (M = P - 1), each
    with a leading axis of 1 to broadcast against the points: its start ``a`` (1, M, d), direction
    ``ab`` (1, M, d), length ``seg`` (1, M), the arc length at its start ``cum`` (1, M) and at its end
    ``end`` (1, M), its length bounded away from 0 ``safe`` (1, M) and that squared ``safe2``."""
    a, b = guide[:-1], guide[1:]                                     # (M, d)
    ab = b - a
    seg = torch.linalg.vector_norm(ab, dim=-1)                       # (M,)
    cum = torch.cat([seg.new_zeros(1), seg.cumsum(0)])[:-1]          # arc length at each segment's start
    safe = seg.clamp_min(1e-9)
    return a[None], ab[None], seg[None], cum[None], (cum + seg)[None], safe[None], (safe ** 2)[None]


def _project(points: torch.Tensor, a: torch.Tensor, ab: torch.Tensor, seg: torch.Tensor, cum: torch.Tensor,
             end: torch.Tensor, safe: torch.Tensor, safe2: torch.Tensor, s0: Optional[torch.Tensor],
             reach: float) -> Tuple[torch.Tensor, torch.Tensor]:
    p = points[:, None]                                              # (N, 1, d)
    t = ((p - a) * ab).sum(-1) / safe2                               # (N, M)
    outside: Optional[torch.Tensor] = None
    if s0 is not None and math.isfinite(reach):
        s0c = s0[:, None]
        lo = ((s0c - reach - cum) / safe).clamp(0, 1)
        hi = ((s0c + reach - cum) / safe).clamp(0, 1)
        t = torch.minimum(torch.maximum(t, lo), hi)
        # a segment wholly outside the window does not count
        outside = (end < s0c - reach) | (cum > s0c + reach)
    else:
        t = t.clamp(0, 1)
    proj = a + t[..., None] * ab
    d = torch.linalg.vector_norm(p - proj, dim=-1)
    if outside is not None:
        d = d.masked_fill(outside, float("inf"))
    k = d.argmin(1, keepdim=True)
    s = (cum + t * seg).gather(1, k).squeeze(1)
    return s, d.gather(1, k).squeeze(1)


def _bonus(state_pt: torch.Tensor, end_pts: torch.Tensor, a: torch.Tensor, ab: torch.Tensor, seg: torch.Tensor,
           cum: torch.Tensor, end: torch.Tensor, safe: torch.Tensor, safe2: torch.Tensor, max_step: float,
           reach: float, off_weight: float, tube: float, tube_steps: float) -> torch.Tensor:
    s0, _ = _project(state_pt[None], a, ab, seg, cum, end, safe, safe2, None, math.inf)
    s, off = _project(end_pts, a, ab, seg, cum, end, safe, safe2, s0.expand(end_pts.shape[0]), reach)
    b = (s - s0 - off_weight * off) / max_step
    if tube > 0:
        b = b - tube_steps * (off > tube).to(b.dtype)
    return b


_bonus_scripted = Scripted(_bonus)
_geometry_scripted = Scripted(_geometry)


def project(points: torch.Tensor, guide: torch.Tensor, s0: Optional[torch.Tensor] = None,
            reach: float = float("inf")) -> Tuple[torch.Tensor, torch.Tensor]:
    """Arc length ``s`` (N,) of each point's nearest point on the polyline ``guide`` and the
    distance ``off`` (N,) to it. With ``s0`` (N,), only the part of the polyline within ``reach``
    arc length of ``s0`` counts (the segment holding ``s0`` always does)."""
    return _project(points, *_geometry(guide), s0, float(reach))


def guide_geometry(guide: torch.Tensor) -> tuple:
    """``guide`` (P, d) prepared for :func:`progress_bonus` (its per-segment terms): a planner that
    ranks many decisions along one demo computes this once per demo."""
    return tuple(_geometry_scripted(guide))


def progress_bonus(state_pt: torch.Tensor, end_pts: torch.Tensor, guide, max_step: float,
                   reach: float, off_weight: float, tube: float = 0.0) -> torch.Tensor:
    """``(s(end) - s(state) - off_weight * off(end)) / max_step`` for one state (d,) and its
    candidates' end points (N, d): demo progress in steps at full speed. With ``tube`` > 0, a
    point farther than ``tube`` from the demo loses ``TUBE_STEPS`` more steps (it ranks below
    every candidate inside the tube that does not go back that far). ``guide``: the polyline (P, d),
    or its :func:`guide_geometry`. Runs as TorchScript (the same operations as :func:`project` twice)."""
    geo = guide_geometry(guide) if isinstance(guide, torch.Tensor) else guide
    return _bonus_scripted(state_pt, end_pts, *geo, float(max_step), float(reach), float(off_weight),
                           float(tube), TUBE_STEPS)


TUBE_STEPS = 1000.0
