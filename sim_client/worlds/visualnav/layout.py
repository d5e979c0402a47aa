"""The VisualNav floor plan as plain numbers, its occupancy grid, grid A* and the turn-then-forward
follower. numpy only: no simulator import, so the geometry can be tested and planned on without
rendering.

Coordinates are MiniWorld's floor plane ``(x, z)`` in metres; the heading ``dir`` is MiniWorld's
angle, forward = ``(cos dir, -sin dir)``. Four rooms laid out 2 x 2 with 1 m thick walls between
them and a 1.4 m doorway through each wall::

        z=9  +---------+   +---------+
             |    B    |===|   C  *  |       * goal (7.5, 7.5)
             +---||----+   +---||----+
             +---||----+   +---||----+  <- Target: a box fills the D-C doorway
             |  A  s   |===|    D    |       s start (3.0, 1.0)
        z=0  +---------+   +---------+
            x=0       x=4 x=5       x=9

Routes from the start to the goal: A -> D -> C (8.4 m, the shortest: what the shortest-path data
drives between these rooms) and A -> B -> C (10.2 m). Target blocks the D-C doorway with a box, so
only A -> B -> C is left.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

FORWARD_STEP = 0.25          # m per move_forward
TURN_DEG = 30.0              # degrees per turn: 12 headings; one H=8 option can turn up to 240 deg
AGENT_RADIUS = 0.3           # MiniWorld collision radius of the agent (its default is 0.4)
GOAL_RADIUS = 0.6            # success: within this distance of the goal
EPISODE_LEN = 500
START = (3.0, 1.0)
START_DIR = -math.pi / 4     # looking along (+x, +z): between the two doorways of room A
GOAL = (7.5, 7.5)
ACTIONS = ("turn_left", "turn_right", "move_forward")   # MiniWorld's action ids 0, 1, 2

# rooms: name -> (min_x, max_x, min_z, max_z), wall / floor textures: every room has its own wall
# colour and floor colour (red brick / dark asphalt, brown planks / checker, tan / green, blue / light
# wood), so that even a view of a wall close up says which room the agent is in
ROOMS: Dict[str, Tuple[Tuple[float, float, float, float], str, str]] = {
    "A": ((0.0, 4.0, 0.0, 4.0), "brick_wall", "asphalt"),
    "B": ((0.0, 4.0, 5.0, 9.0), "wood_planks", "floor_tiles_bw"),
    "C": ((5.0, 9.0, 5.0, 9.0), "cardboard", "grass"),
    "D": ((5.0, 9.0, 0.0, 4.0), "water", "wood"),
}
# doors: (room a, room b, axis of the opening, lo, hi): "z" = opening spans z (rooms side by side in x)
DOORS: Tuple[Tuple[str, str, str, float, float], ...] = (
    ("A", "D", "z", 1.3, 2.7),
    ("A", "B", "x", 1.3, 2.7),
    ("B", "C", "z", 6.3, 7.7),
    ("D", "C", "x", 6.3, 7.7),
)


@dataclass(frozen=True)
class BoxSpec:
    name: str
    pos: Tuple[float, float]     # centre (x, z)
    size: Tuple[float, float, float]   # sx, sy (height), sz
    color: str

    @property
    def radius(self) -> float:   # MiniWorld's collision radius for a Box
        return math.hypot(self.size[0], self.size[2]) / 2


FURNITURE: Tuple[BoxSpec, ...] = (
    BoxSpec("A-table", (0.7, 0.7), (0.8, 0.7, 0.8), "yellow"),
    BoxSpec("B-shelf", (0.7, 8.3), (0.8, 1.4, 0.8), "blue"),
    BoxSpec("C-table", (5.7, 8.3), (0.8, 0.7, 0.8), "purple"),
    BoxSpec("D-cabinet", (8.3, 0.7), (0.8, 1.2, 0.8), "green"),
)
# Target: a box filling the D-C doorway (its radius + the agent's radius > half the opening)
BLOCKERS: Dict[str, Tuple[BoxSpec, ...]] = {
    "Source": (),
    "Target": (BoxSpec("D-C blocker", (7.0, 4.5), (1.4, 1.0, 1.0), "red"),),
}
VARIANTS = tuple(BLOCKERS)


def boxes(variant: str) -> Tuple[BoxSpec, ...]:
    if variant not in BLOCKERS:
        raise ValueError(f"unknown VisualNav variant {variant!r}; choose from {', '.join(BLOCKERS)}")
    return FURNITURE + BLOCKERS[variant]


def door_rect(door, extend: float) -> Tuple[float, float, float, float]:
    """The corridor through a doorway as (min_x, max_x, min_z, max_z), ``extend`` m into both rooms."""
    a, b, axis, lo, hi = door
    ra, rb = ROOMS[a][0], ROOMS[b][0]
    if axis == "z":      # rooms side by side in x
        x0, x1 = min(ra[1], rb[1]), max(ra[0], rb[0])
        return (x0 - extend, x1 + extend, lo, hi)
    z0, z1 = min(ra[3], rb[3]), max(ra[2], rb[2])
    return (lo, hi, z0 - extend, z1 + extend)


def is_free(x: np.ndarray, z: np.ndarray, variant: str, clearance: float) -> np.ndarray:
    """True where a disc of radius ``clearance`` at (x, z) touches no wall and no box."""
    x, z = np.asarray(x, float), np.asarray(z, float)
    ok = np.zeros(np.broadcast(x, z).shape, bool)
    for (x0, x1, z0, z1), _, _ in ROOMS.values():
        ok |= (x >= x0 + clearance) & (x <= x1 - clearance) & (z >= z0 + clearance) & (z <= z1 - clearance)
    for door in DOORS:
        x0, x1, z0, z1 = door_rect(door, extend=1.0)
        if door[2] == "z":
            ok |= (x >= x0) & (x <= x1) & (z >= z0 + clearance) & (z <= z1 - clearance)
        else:
            ok |= (x >= x0 + clearance) & (x <= x1 - clearance) & (z >= z0) & (z <= z1)
    for b in boxes(variant):
        ok &= np.hypot(x - b.pos[0], z - b.pos[1]) >= b.radius + clearance
    return ok


def room_of(x: float, z: float) -> Optional[str]:
    for name, ((x0, x1, z0, z1), _, _) in ROOMS.items():
        if x0 <= x <= x1 and z0 <= z <= z1:
            return name
    return None


# --------------------------------------------------------------------------- grid A*

CELL = 0.1
EXTENT = (0.0, 9.0, 0.0, 9.0)
PLAN_CLEARANCE = AGENT_RADIUS + 0.15     # the planner keeps this far from walls and boxes


class Grid:
    """Occupancy grid (cell centres every ``CELL`` m) of one variant at a planning clearance."""

    def __init__(self, variant: str, clearance: float = PLAN_CLEARANCE, cell: float = CELL):
        self.variant, self.cell, self.clearance = variant, cell, clearance
        self.xs = np.arange(EXTENT[0] + cell / 2, EXTENT[1], cell)
        self.zs = np.arange(EXTENT[2] + cell / 2, EXTENT[3], cell)
        X, Z = np.meshgrid(self.xs, self.zs, indexing="ij")
        self.free = is_free(X, Z, variant, clearance)

    def index(self, x: float, z: float) -> Tuple[int, int]:
        i = int(np.clip(round((x - self.xs[0]) / self.cell), 0, len(self.xs) - 1))
        j = int(np.clip(round((z - self.zs[0]) / self.cell), 0, len(self.zs) - 1))
        return i, j

    def nearest_free(self, x: float, z: float) -> Tuple[int, int]:
        i, j = self.index(x, z)
        if self.free[i, j]:
            return i, j
        fi, fj = np.nonzero(self.free)
        k = int(np.argmin((fi - i) ** 2 + (fj - j) ** 2))
        return int(fi[k]), int(fj[k])

    def point(self, ij) -> Tuple[float, float]:
        return float(self.xs[ij[0]]), float(self.zs[ij[1]])

    def free_points(self) -> np.ndarray:
        fi, fj = np.nonzero(self.free)
        return np.stack([self.xs[fi], self.zs[fj]], axis=1)


_NEIGHBOURS = [(di, dj, math.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]


def astar(grid: Grid, start: Sequence[float], goal: Sequence[float]) -> Optional[np.ndarray]:
    """8-connected A* on the grid; returns (n, 2) points from start to goal (metres) or None."""
    s, g = grid.nearest_free(*start), grid.nearest_free(*goal)
    free = grid.free
    nx, nz = free.shape
    h = lambda ij: math.hypot(ij[0] - g[0], ij[1] - g[1])  # noqa: E731
    best = {s: 0.0}
    parent = {s: None}
    heap = [(h(s), 0.0, s)]
    while heap:
        _, cost, cur = heapq.heappop(heap)
        if cur == g:
            break
        if cost > best.get(cur, math.inf):
            continue
        for di, dj, w in _NEIGHBOURS:
            n = (cur[0] + di, cur[1] + dj)
            if not (0 <= n[0] < nx and 0 <= n[1] < nz) or not free[n]:
                continue
            if di and dj and not (free[cur[0] + di, cur[1]] and free[cur[0], cur[1] + dj]):
                continue       # no corner cutting
            c = cost + w
            if c < best.get(n, math.inf):
                best[n], parent[n] = c, cur
                heapq.heappush(heap, (c + h(n), c, n))
    if g not in parent:
        return None
    path = [g]
    while parent[path[-1]] is not None:
        path.append(parent[path[-1]])
    pts = np.array([grid.point(ij) for ij in reversed(path)])
    pts[0] = start
    pts[-1] = goal if grid.free[grid.index(*goal)] else pts[-1]
    return pts


def path_length(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


def point_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of each of ``points`` (n, 2) to the polyline ``line`` (m, 2)."""
    p = np.asarray(points, float)[:, None, :]
    a, b = line[:-1][None], line[1:][None]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    d = np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)
    return d.min(axis=1)


# --------------------------------------------------------------------------- follower

def heading_to(dx: float, dz: float) -> float:
    """MiniWorld heading that looks along (dx, dz) (forward = (cos dir, -sin dir))."""
    return math.atan2(-dz, dx)


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Follower:
    """Turn-then-forward along a path: turn toward a point ``lookahead`` m ahead on the path while
    the heading error exceeds half a turn step, else step forward. ``act(pos, dir) -> action id``."""

    def __init__(self, path: np.ndarray, lookahead: float = 0.5, turn_deg: float = TURN_DEG):
        self.path = np.asarray(path, float)
        self.lookahead = lookahead
        self.tol = math.radians(turn_deg) / 2 + 1e-6
        self.k = 0                  # index of the path segment we are on

    def remaining(self, pos) -> float:
        return float(np.linalg.norm(self.path[-1] - np.asarray(pos)))

    def act(self, pos, direction: float) -> int:
        pos = np.asarray(pos, float)
        # advance along the path: the nearest path point from the current segment on
        d = np.linalg.norm(self.path[self.k:] - pos, axis=1)
        self.k += int(np.argmin(d[: 20]))
        seg = np.linalg.norm(np.diff(self.path[self.k:], axis=0), axis=1)
        acc = np.concatenate([[0.0], np.cumsum(seg)])
        j = self.k + int(np.searchsorted(acc, self.lookahead))
        tgt = self.path[min(j, len(self.path) - 1)]
        dx, dz = tgt - pos
        if math.hypot(dx, dz) < 1e-6:
            return 2
        err = wrap(heading_to(dx, dz) - direction)
        if abs(err) > self.tol:
            return 0 if err > 0 else 1       # turn_left increases dir
        return 2
