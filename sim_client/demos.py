"""Observation-only demonstrations: generation in target worlds, and loading from files.

A demo is a (T, skill_dim) float array of positions, the world's ``skill_slice`` of its state
(e.g. x, y on Maze2D; the gripper's x, y, z on FetchReach). Files: plain text (one position per line, numbers separated by
commas and/or spaces, ``#`` comments allowed), ``.json`` (a list of lists) or ``.npy`` (T x d).
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.specs import WorldSpec
from sim_client.worlds import get_world


class DemoError(ValueError):
    """A demo file that cannot be used; the message is one line naming the file and the problem."""


def validate_demo(demo, spec: WorldSpec, name: str = "demo") -> np.ndarray:
    try:
        arr = np.asarray(demo, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DemoError(f"{name}: holds non-numbers ({e})") from None
    if arr.size == 0:
        raise DemoError(f"{name}: the demo is empty")
    if arr.ndim == 1 and arr.size == spec.skill_dim:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != spec.skill_dim:
        raise DemoError(f"{name}: expected {spec.skill_dim} numbers per point ({spec.name} positions), "
                        f"got shape {tuple(arr.shape)}")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise DemoError(f"{name}: point {int(np.argmax(bad)) + 1} is not finite (NaN or inf)")
    lo, hi = np.asarray(spec.bounds_low), np.asarray(spec.bounds_high)
    out = ((arr < lo) | (arr > hi)).any(axis=1)
    if out.any():
        i = int(np.argmax(out))
        raise DemoError(f"{name}: point {i + 1} {arr[i].round(4).tolist()} lies outside the {spec.name} "
                        f"workspace {list(lo)}..{list(hi)}")
    return arr


def load_demo(path, env: str) -> np.ndarray:
    """Load and validate a demo file for world ``env``; raises DemoError with one clear line on any problem."""
    world = get_world(env)
    if world.load_demo is not None:         # a world with its own demo format (e.g. image frames)
        try:
            return np.asarray(world.load_demo(path))
        except (ValueError, OSError) as e:
            raise DemoError(str(e)) from None
    spec = world.spec
    path = Path(path)
    if not path.is_file():
        raise DemoError(f"{path}: no such file")
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            arr = np.load(path, allow_pickle=False)
        elif suffix == ".json":
            arr = json.loads(path.read_text())
        else:
            rows = []
            for ln, line in enumerate(path.read_text().splitlines(), 1):
                line = line.split("#", 1)[0].strip()
                if not line:
                    continue
                parts = [p for p in re.split(r"[,\s;]+", line) if p]
                try:
                    rows.append([float(p) for p in parts])
                except ValueError:
                    raise DemoError(f"{path}: line {ln} holds non-numbers: {line[:60]!r}") from None
                if len(rows[-1]) != len(rows[0]):
                    raise DemoError(f"{path}: line {ln} has {len(rows[-1])} numbers, line 1 has {len(rows[0])}")
            arr = rows
    except DemoError:
        raise
    except (ValueError, UnicodeDecodeError, OSError) as e:
        raise DemoError(f"{path}: cannot read ({type(e).__name__}: {str(e).splitlines()[0][:100]})") from None
    return validate_demo(arr, spec, str(path))


def save_demo(path, demo: np.ndarray) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    demo = np.asarray(demo, dtype=np.float64)
    if path.suffix.lower() == ".npy":
        np.save(path, demo, allow_pickle=False)
    elif path.suffix.lower() == ".json":
        path.write_text(json.dumps(demo.round(5).tolist()))
    else:
        path.write_text("".join(", ".join(f"{v:.4f}" for v in row) + "\n" for row in demo))
    return path


def polyline(corners, spacing: float) -> np.ndarray:
    """Straight segments through ``corners`` sampled at a constant ``spacing`` (a hand-drawn demo)."""
    corners = np.asarray(corners, dtype=np.float64)
    pts = [corners[0]]
    for a, b in zip(corners[:-1], corners[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        pts.extend(a + (b - a) * (i / n) for i in range(1, n + 1))
    return np.asarray(pts)


@dataclass(frozen=True)
class SuiteDemo:
    """One demo of a world's robustness family (``World.demo_suite``; ``benchmarks/demo_suite.py``)."""
    name: str
    target: str
    points: np.ndarray          # (T, skill_dim)
    category: str               # what it tests: route, corners, spacing, jitter, edge, rim end, ...


def jittered(points, sigma: float, seed: int, low, high) -> np.ndarray:
    """Gaussian noise of ``sigma`` on every point but the first and last, clipped to [low, high]."""
    pts = np.asarray(points, dtype=np.float64)
    out = pts + np.random.default_rng(seed).normal(0.0, sigma, pts.shape)
    out[0], out[-1] = pts[0], pts[-1]
    return np.clip(out, low, high)


def builtin_demo(env: str, target: str, seed: int = 0) -> np.ndarray:
    """The world's own demonstration of ``target`` (observation-only positions, (T, skill_dim));
    "Source" too, where the world's demo function draws one there (an in-domain demo)."""
    world = get_world(env)
    if target not in world.env_ids:
        world.check_target(target)
    world.register()
    return np.asarray(world.demo(target, seed=seed))
