"""A maze as plain data, and what follows from the map alone. Numpy only, no I/O.

A :class:`MazeLayout` is a grid of walls (row 0 on top, 1 = wall), its start cells, its goal cell
and the cells each target variant blocks ("Source" blocks none). Everything the maze worlds need
about routes is computed from it here: free cells, shortest paths through the cell graph (BFS),
a route's corners, and the *passages* that tell routes apart.

Maze frame: the centre of the cell in column ``x`` and row-from-the-bottom ``y`` is at ``(x, y)``,
one unit per cell (PointMaze's own frame is centred on the map: ``maze = mujoco + offset``).

The text format (:func:`parse_map`; a file's contents, read by the caller)::

    // a comment line
    #######
    #S....#          # wall   . open   S start cell (one or more)   G goal cell (exactly one)
    #.#.#.#
    #.#.#.#
    #....G#
    #######
    target T1: 3,2 5,2     // the cells (x, y) target T1 blocks (maze frame: x = column from the
    target T2: 1,2 5,2     // left, y = row from the bottom, both from 0)
    episode_len: 350       // optional settings of the world built from the map
    horizon: 32

The map's border must be walls; every target must leave the goal reachable from every start.
"""
from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass, field
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

Cell = Tuple[int, int]          # (x, y) in the maze frame
MOVES: Tuple[Cell, ...] = ((1, 0), (-1, 0), (0, 1), (0, -1))
GOAL_RADIUS = 0.5               # reward 1 within this distance of the goal cell's centre
SETTINGS = ("episode_len", "horizon")


class MapError(ValueError):
    """A map that cannot be used; the message is one line saying where and why."""


@dataclass(frozen=True)
class MazeLayout:
    grid: Tuple[Tuple[int, ...], ...]                 # rows, row 0 on top; 1 = wall, 0 = open
    starts: Tuple[Cell, ...]                          # start cells (a reset picks one; demos start at the first)
    goal: Cell
    targets: Mapping[str, Tuple[Cell, ...]] = field(default_factory=dict)   # target -> blocked cells
    settings: Mapping[str, int] = field(default_factory=dict)              # episode_len, horizon (optional)

    def __post_init__(self):
        object.__setattr__(self, "grid", tuple(tuple(int(v) for v in row) for row in self.grid))
        object.__setattr__(self, "starts", tuple(_cell(c) for c in self.starts))
        object.__setattr__(self, "goal", _cell(self.goal))
        object.__setattr__(self, "targets", {str(t): tuple(_cell(c) for c in cells) for t, cells in self.targets.items()})
        object.__setattr__(self, "settings", {str(k): int(v) for k, v in self.settings.items()})
        self.validate()

    # ------------------------------------------------------------------ shape and frame
    @property
    def n_rows(self) -> int:
        return len(self.grid)

    @property
    def n_cols(self) -> int:
        return len(self.grid[0])

    @property
    def offset(self) -> np.ndarray:
        """``maze = mujoco + offset`` (PointMaze's frame is centred on the map)."""
        return np.array([self.n_cols / 2 - 0.5, self.n_rows / 2 - 0.5])

    @property
    def bounds(self) -> Tuple[Tuple[float, float], Tuple[float, float]]:
        """The box inside the outer walls, (low, high) in the maze frame."""
        return (0.5, 0.5), (self.n_cols - 1.5, self.n_rows - 1.5)

    @property
    def variants(self) -> Tuple[str, ...]:
        return ("Source",) + tuple(self.targets)

    def cell_rowcol(self, cell: Cell) -> Tuple[int, int]:
        """Maze-frame cell (x, y) -> (row, col) of the map."""
        x, y = cell
        return self.n_rows - 1 - y, x

    def rowcol_cell(self, row: int, col: int) -> Cell:
        return col, self.n_rows - 1 - row

    # ------------------------------------------------------------------ cells of a variant
    def check_variant(self, variant: str) -> str:
        if variant not in self.variants:
            raise ValueError(f"unknown maze variant {variant!r}; choose one of {', '.join(self.variants)}")
        return variant

    def blocked(self, variant: str = "Source") -> Tuple[Cell, ...]:
        return () if self.check_variant(variant) == "Source" else self.targets[variant]

    def maze_map(self, variant: str = "Source") -> List[List[int]]:
        """The map of a variant (row 0 on top, 1 = wall): the Source map with the variant's cells walled."""
        m = [list(row) for row in self.grid]
        for cell in self.blocked(variant):
            r, c = self.cell_rowcol(cell)
            m[r][c] = 1
        return m

    def free_cells(self, variant: str = "Source") -> List[Cell]:
        """Open cells, in map order (row 0 on top, left to right)."""
        m = self.maze_map(variant)
        return [self.rowcol_cell(r, c) for r in range(self.n_rows) for c in range(self.n_cols) if m[r][c] == 0]

    def wall_cells(self, variant: str = "Source") -> List[Cell]:
        m = self.maze_map(variant)
        return [self.rowcol_cell(r, c) for r in range(self.n_rows) for c in range(self.n_cols) if m[r][c] == 1]

    def is_free(self, cell: Cell, variant: str = "Source") -> bool:
        x, y = cell
        if not (0 <= x < self.n_cols and 0 <= y < self.n_rows):
            return False
        r, c = self.cell_rowcol((x, y))
        return self.grid[r][c] == 0 and (x, y) not in self.blocked(variant)

    def neighbours(self, cell: Cell, variant: str = "Source") -> List[Cell]:
        return [(cell[0] + dx, cell[1] + dy) for dx, dy in MOVES if self.is_free((cell[0] + dx, cell[1] + dy), variant)]

    # ------------------------------------------------------------------ routes
    def shortest_path(self, start: Cell, goal: Cell, variant: str = "Source",
                      rng: Optional[np.random.Generator] = None) -> List[Cell]:
        """Cells from start to goal through the variant's free-cell graph (BFS; neighbours in the
        order of ``MOVES``, or in a random order per expanded cell when ``rng`` is given)."""
        return shortest_path(set(self.free_cells(variant)), _cell(start), _cell(goal), rng, variant)

    def route(self, variant: str = "Source", start: Optional[Cell] = None, goal: Optional[Cell] = None) -> List[Cell]:
        """The variant's route: the shortest path from ``start`` (default: the first start cell)
        to ``goal`` (default: the goal cell), ties broken by the order of ``MOVES``."""
        return self.shortest_path(self.starts[0] if start is None else start,
                                  self.goal if goal is None else goal, variant)

    def route_length(self, variant: str = "Source") -> int:
        """Cell-to-cell moves of the variant's route (its length in maze units)."""
        return len(self.route(variant)) - 1

    def passages(self) -> Dict[Cell, Tuple[Cell, ...]]:
        """For each cell some target blocks, its passage: the straight corridor through it in the
        Source map (the blocked cell and the open cells in line with it that have exactly their two
        in-line neighbours open), so "did a path take this passage" does not hinge on one cell."""
        out: Dict[Cell, Tuple[Cell, ...]] = {}
        for cells in self.targets.values():
            for b in cells:
                if b not in out:
                    out[b] = straight_corridor(self, b)
        return out

    def route_cells(self) -> Dict[str, Tuple[Cell, ...]]:
        """Per target, where a piece of trajectory shows that it follows this target's route: the
        cells of the passages its route takes and no other target's route takes; failing those
        (e.g. a single target), the cells its route passes that neither another target's route
        nor the Source route passes."""
        routes = {t: set(self.route(t)) for t in self.targets}
        taken = {t: [p for p in self.passages().values() if routes[t] & set(p)] for t in self.targets}
        out = {}
        for t in self.targets:
            own = [p for p in taken[t] if not any(set(p) & routes[u] for u in self.targets if u != t)]
            cells = tuple(dict.fromkeys(c for p in own for c in p))
            if not cells:
                others = set(self.route("Source")).union(*[routes[u] for u in self.targets if u != t])
                cells = tuple(c for c in self.route(t) if c not in others)
            out[t] = cells
        return out

    # ------------------------------------------------------------------ checks and plain data
    def validate(self) -> None:
        if not self.grid or any(len(row) != len(self.grid[0]) for row in self.grid):
            raise MapError("the map must be a non-empty rectangle (every row as long as the first)")
        if self.n_rows < 3 or self.n_cols < 3:
            raise MapError(f"the map is {self.n_rows} x {self.n_cols}; it needs at least 3 x 3 (walls around open cells)")
        if any(v not in (0, 1) for row in self.grid for v in row):
            raise MapError("map cells must be 0 (open) or 1 (wall)")
        border = [self.grid[0], self.grid[-1], [row[0] for row in self.grid], [row[-1] for row in self.grid]]
        if any(v != 1 for line in border for v in line):
            raise MapError("the map's border must be walls (the ball would leave the maze)")
        if not self.starts:
            raise MapError("the map has no start cell (S)")
        for name, cell in [("start", c) for c in self.starts] + [("goal", self.goal)]:
            if not self.is_free(cell):
                raise MapError(f"the {name} cell {cell} is not an open cell of the map")
        for t, cells in self.targets.items():
            if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", t) or t == "Source":
                raise MapError(f"target name {t!r}: letters, digits and _, starting with a letter, not 'Source'")
            if not cells:
                raise MapError(f"target {t} blocks no cell")
            for c in cells:
                if not self.is_free(c):
                    raise MapError(f"target {t} blocks {c}, which is not an open cell of the map")
                if c == self.goal or c in self.starts:
                    raise MapError(f"target {t} blocks {c}, a start or the goal cell")
            for s in self.starts:
                try:
                    self.shortest_path(s, self.goal, t)
                except ValueError:
                    raise MapError(f"target {t} leaves no way from the start {s} to the goal {self.goal}") from None
        for s in self.starts:
            try:
                self.shortest_path(s, self.goal)
            except ValueError:
                raise MapError(f"no way from the start {s} to the goal {self.goal}") from None
        bad = set(self.settings) - set(SETTINGS)
        if bad:
            raise MapError(f"unknown map setting(s) {', '.join(sorted(bad))}; known: {', '.join(SETTINGS)}")
        if any(v < 1 for v in self.settings.values()):
            raise MapError("map settings must be positive integers")

    def to_dict(self) -> dict:
        """JSON-ready plain data (Gymnasium keyword arguments, dataset metadata)."""
        return {"grid": [list(r) for r in self.grid], "starts": [list(c) for c in self.starts],
                "goal": list(self.goal), "targets": {t: [list(c) for c in cs] for t, cs in self.targets.items()},
                "settings": dict(self.settings)}

    @classmethod
    def from_dict(cls, d: Mapping) -> "MazeLayout":
        return cls(grid=d["grid"], starts=d["starts"], goal=d["goal"], targets=d.get("targets", {}),
                   settings=d.get("settings", {}))

    def to_text(self) -> str:
        """The map in the text format of :func:`parse_map` (round trip)."""
        rows = []
        for r, row in enumerate(self.grid):
            chars = []
            for c, v in enumerate(row):
                cell = self.rowcol_cell(r, c)
                chars.append("#" if v else "G" if cell == self.goal else "S" if cell in self.starts else ".")
            rows.append("".join(chars))
        rows += [f"target {t}: " + " ".join(f"{x},{y}" for x, y in cs) for t, cs in self.targets.items()]
        rows += [f"{k}: {v}" for k, v in self.settings.items()]
        return "\n".join(rows) + "\n"


def _cell(c) -> Cell:
    x, y = c
    return int(x), int(y)


def shortest_path(free, start: Cell, goal: Cell, rng: Optional[np.random.Generator] = None,
                  where: str = "the maze") -> List[Cell]:
    """BFS over a set of free cells; the random tie-breaking draws one permutation per expanded cell."""
    if start not in free or goal not in free:
        raise ValueError(f"start {start} or goal {goal} is not a free cell of {where}")
    prev: Dict[Cell, Optional[Cell]] = {start: None}
    queue = deque([start])
    while queue:
        cur = queue.popleft()
        if cur == goal:
            break
        order = MOVES if rng is None else [MOVES[i] for i in rng.permutation(4)]
        for dx, dy in order:
            nxt = (cur[0] + dx, cur[1] + dy)
            if nxt in free and nxt not in prev:
                prev[nxt] = cur
                queue.append(nxt)
    if goal not in prev:
        raise ValueError(f"no path from {start} to {goal} in {where}")
    path = [goal]
    while prev[path[-1]] is not None:
        path.append(prev[path[-1]])
    return path[::-1]


def corners(path: Sequence[Cell]) -> List[Cell]:
    """The first cell, every cell where the path turns, and the last."""
    path = [tuple(c) for c in path]
    if len(path) <= 2:
        return list(path)
    out = [path[0]]
    for a, b, c in zip(path[:-2], path[1:-1], path[2:]):
        if (b[0] - a[0], b[1] - a[1]) != (c[0] - b[0], c[1] - b[1]):
            out.append(b)
    out.append(path[-1])
    return out


def cell_centres(path: Sequence[Cell]) -> np.ndarray:
    return np.asarray(path, dtype=float).reshape(-1, 2)


def straight_corridor(layout: MazeLayout, cell: Cell) -> Tuple[Cell, ...]:
    """``cell`` and the Source cells in line with it through which a corridor runs straight."""
    def straight(c: Cell):
        n = layout.neighbours(c)
        if len(n) != 2:
            return None
        (ax, ay), (bx, by) = n
        if ax == bx or ay == by:
            d = (ax - c[0], ay - c[1])
            if (bx - c[0], by - c[1]) == (-d[0], -d[1]):
                return d
        return None

    axis = straight(cell)
    out = [cell]
    if axis is None:
        return tuple(out)
    for d in (axis, (-axis[0], -axis[1])):
        c = (cell[0] + d[0], cell[1] + d[1])
        while layout.is_free(c) and straight(c) in (d, (-d[0], -d[1])):
            out.append(c)
            c = (c[0] + d[0], c[1] + d[1])
    return tuple(sorted(out, key=lambda c: (c[0], c[1])))


def cell_of(xy) -> np.ndarray:
    """Maze-frame positions (..., 2) -> integer cells (..., 2)."""
    return np.floor(np.asarray(xy) + 0.5).astype(int)


_DECL = re.compile(r"^(?:target\s+(?P<target>\S+)|(?P<key>[A-Za-z_]+))\s*:\s*(?P<value>.*)$")


def parse_map(text: str, where: str = "map") -> MazeLayout:
    """A layout from the text format (module docstring). Errors name ``where`` and the line."""
    grid: List[List[int]] = []
    starts_rc: List[Tuple[int, int]] = []
    goals_rc: List[Tuple[int, int]] = []
    targets: Dict[str, List[Cell]] = {}
    settings: Dict[str, int] = {}
    rows_done = False
    for ln, raw in enumerate(text.splitlines(), 1):
        line = raw.split("//", 1)[0].strip()
        if not line:
            if grid:
                rows_done = True
            continue
        if set(line) <= set("#.SG"):
            if rows_done:
                raise MapError(f"{where}: line {ln}: a map row after the map ended (one grid per file)")
            r = len(grid)
            grid.append([1 if ch == "#" else 0 for ch in line])
            starts_rc += [(r, c) for c, ch in enumerate(line) if ch == "S"]
            goals_rc += [(r, c) for c, ch in enumerate(line) if ch == "G"]
            continue
        if grid:
            rows_done = True
        m = _DECL.match(line)
        if not m:
            raise MapError(f"{where}: line {ln}: expected a map row of # . S G, 'target NAME: x,y ...' or "
                           f"'{'|'.join(SETTINGS)}: N', got {line[:60]!r}")
        if m.group("target"):
            name = m.group("target")
            if name in targets:
                raise MapError(f"{where}: line {ln}: target {name} declared twice")
            try:
                targets[name] = [_parse_cell(tok) for tok in re.split(r"[\s;]+", m.group("value").strip()) if tok]
            except ValueError:
                raise MapError(f"{where}: line {ln}: target {name}: cells are x,y pairs of integers, "
                               f"got {m.group('value')[:60]!r}") from None
        else:
            key = m.group("key")
            if key not in SETTINGS:
                raise MapError(f"{where}: line {ln}: unknown setting {key!r}; known: {', '.join(SETTINGS)} "
                               f"(targets are 'target NAME: x,y ...')")
            try:
                settings[key] = int(m.group("value"))
            except ValueError:
                raise MapError(f"{where}: line {ln}: {key} must be an integer, got {m.group('value')[:30]!r}") from None
    if not grid:
        raise MapError(f"{where}: no map rows (# wall, . open, S start, G goal)")
    if len(goals_rc) != 1:
        raise MapError(f"{where}: the map needs exactly one goal cell G, it has {len(goals_rc)}")
    n_rows = len(grid)
    to_cell = lambda rc: (rc[1], n_rows - 1 - rc[0])   # noqa: E731
    try:
        return MazeLayout(grid=grid, starts=[to_cell(rc) for rc in starts_rc], goal=to_cell(goals_rc[0]),
                          targets=targets, settings=settings)
    except MapError as e:
        raise MapError(f"{where}: {e}") from None


def _parse_cell(tok: str) -> Cell:
    x, y = tok.split(",")
    return int(x), int(y)


def layout_from_rows(rows: Sequence[Sequence], start_rowcol: Tuple[int, int], goal_rowcol: Tuple[int, int],
                     targets: Optional[Mapping[str, Sequence[Cell]]] = None,
                     settings: Optional[Mapping[str, int]] = None) -> MazeLayout:
    """A layout from a gymnasium-robotics style map (lists of 1 / 0, or the letters "r", "g", "c"
    of its reset and goal cells, which count as open) with the start and goal given as (row, col)."""
    grid = [[1 if v == 1 else 0 for v in row] for row in rows]
    n = len(grid)
    cell = lambda rc: (rc[1], n - 1 - rc[0])   # noqa: E731
    return MazeLayout(grid=grid, starts=[cell(start_rowcol)], goal=cell(goal_rowcol), targets=dict(targets or {}),
                      settings=dict(settings or {}))
