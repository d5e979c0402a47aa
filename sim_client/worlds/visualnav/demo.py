"""Image demonstrations: the built-in demo (frames along the open route of a target), the loader
(``.npy`` of (T, 64, 64, 3) uint8, or a folder of PNGs read in name order) and a PNG filmstrip."""
from __future__ import annotations

from pathlib import Path
from typing import Tuple

import numpy as np

from sim_client.worlds.visualnav import layout as L
from sim_client.worlds.base import state_of

IMG_SHAPE = (64, 64, 3)


def record_demo(target: str = "Target", seed: int = 0) -> Tuple[np.ndarray, np.ndarray]:
    """Drive the shortest route of ``target`` without noise; returns frames (T, 64, 64, 3) uint8 and
    the positions (T, 2) they were seen from (the demonstrated path, for Cost and plots only)."""
    from sim_client.worlds.visualnav.env import VisualNavEnv

    env = VisualNavEnv(target)
    obs, info = env.reset(seed=seed)
    path = L.astar(L.Grid(target), L.START, L.GOAL)
    if path is None:
        raise RuntimeError(f"no route from start to goal in {target}")
    follower = L.Follower(path)
    frames, pos = [obs.reshape(IMG_SHAPE)], [info["pos"]]
    for _ in range(L.EPISODE_LEN):
        x, z, d = env.pose()
        obs, _, term, trunc, info = env.step(follower.act((x, z), d))
        frames.append(obs.reshape(IMG_SHAPE))
        pos.append(info["pos"])
        if term or trunc:
            break
    env.close()
    if not info["success"]:
        raise RuntimeError(f"the demo driver did not reach the goal of {target}")
    return np.stack(frames).astype(np.uint8), np.asarray(pos)


_ROUTES = {}


def demo_route(target: str = "Target") -> np.ndarray:
    """The positions of the built-in demo (cached: the demo is deterministic)."""
    if target not in _ROUTES:
        _ROUTES[target] = record_demo(target)[1]
    return _ROUTES[target]


def check_frames(frames: np.ndarray, where: str = "demo") -> np.ndarray:
    a = np.asarray(frames)
    if a.ndim == 2 and a.shape[1] == int(np.prod(IMG_SHAPE)):
        a = a.reshape((-1,) + IMG_SHAPE)
    if a.ndim != 4 or a.shape[1:] != IMG_SHAPE:
        raise ValueError(f"{where}: expected frames of shape (T, 64, 64, 3), got {a.shape}")
    if a.dtype != np.uint8:
        if a.size and (np.nanmin(a) < 0 or np.nanmax(a) > 255 or not np.all(np.isfinite(a))):
            raise ValueError(f"{where}: pixel values must lie in [0, 255]")
        a = np.rint(a).astype(np.uint8)
    if len(a) < 2:
        raise ValueError(f"{where}: a demo needs at least 2 frames, got {len(a)}")
    return a


def load_demo(path) -> np.ndarray:
    """(T, 64, 64, 3) uint8 from a ``.npy`` file (no pickle) or a folder of PNG frames."""
    p = Path(path)
    if p.is_dir():
        from PIL import Image

        files = sorted(f for f in p.iterdir() if f.suffix.lower() == ".png")
        if not files:
            raise FileNotFoundError(f"{p}: no PNG frames in this folder")
        frames = [np.asarray(Image.open(f).convert("RGB")) for f in files]
        return check_frames(np.stack(frames), str(p))
    if p.suffix == ".npy":
        return check_frames(np.load(p, allow_pickle=False), str(p))
    raise ValueError(f"{p}: an image demo is a .npy file or a folder of PNGs")


def save_demo(path, frames: np.ndarray) -> Path:
    """``.npy`` (T, 64, 64, 3) uint8, or a folder of PNGs when ``path`` has no suffix."""
    frames = check_frames(frames)
    p = Path(path)
    if p.suffix == ".npy":
        p.parent.mkdir(parents=True, exist_ok=True)
        np.save(p, frames, allow_pickle=False)
        return p
    if p.suffix:
        raise ValueError(f"{p}: write an image demo as .npy or as a folder (no suffix)")
    from PIL import Image

    p.mkdir(parents=True, exist_ok=True)
    for k, f in enumerate(frames):
        Image.fromarray(f).save(p / f"frame_{k:04d}.png")
    return p


def filmstrip(frames: np.ndarray, out_png, per_row: int = 10, scale: int = 2) -> Path:
    """All frames in order, left to right then top to bottom (as the paper's Figure 5), 1 px gaps."""
    from PIL import Image

    frames = check_frames(frames)
    T = len(frames)
    rows = -(-T // per_row)
    h, w = IMG_SHAPE[:2]
    sheet = np.full((rows * (h + 1) + 1, per_row * (w + 1) + 1, 3), 255, np.uint8)
    for k, f in enumerate(frames):
        r, c = divmod(k, per_row)
        sheet[1 + r * (h + 1):1 + r * (h + 1) + h, 1 + c * (w + 1):1 + c * (w + 1) + w] = f
    img = Image.fromarray(sheet)
    img = img.resize((img.width * scale, img.height * scale), Image.NEAREST)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    img.save(out)
    return out


def demo_from_path(target: str, points, seed: int = 0) -> Tuple[np.ndarray, np.ndarray]:
    """An image demo from a path drawn on the floor plan (``World.demo_from_path``): the agent is put
    at the path's first point looking along it and driven along the path (turn-then-forward, as the
    built-in demo); returns the frames seen, (T, 64*64*3) uint8, and the positions (T, 2) they were
    seen from. A path that runs into a wall makes frames of that wall: the positions show where."""
    from sim_client.worlds.visualnav.env import VisualNavEnv

    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
        raise ValueError(f"a VisualNav path is (T >= 2, 2) floor positions (x, z), got shape {pts.shape}")
    if not bool(L.is_free(pts[0, 0], pts[0, 1], target, L.AGENT_RADIUS)):
        raise ValueError(f"the path starts at {pts[0].round(2).tolist()}, inside a wall or a box")
    step = np.diff(pts, axis=0)
    moving = np.nonzero(np.linalg.norm(step, axis=1) > 1e-6)[0]
    if not len(moving):
        raise ValueError("the path has no length: all its points coincide")
    dx, dz = step[moving[0]]
    # dense points along the path (the follower looks ahead along them)
    seg = np.linalg.norm(step, axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.linspace(0.0, s[-1], max(2, int(np.ceil(s[-1] / (L.FORWARD_STEP / 2))) + 1))
    dense = np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], axis=1)
    env = VisualNavEnv(target, start=tuple(pts[0]), start_dir=L.heading_to(dx, dz))
    try:
        obs, info = env.reset(seed=seed)
        follower = L.Follower(dense)
        frames, pos = [state_of(obs)], [info["pos"]]
        for _ in range(L.EPISODE_LEN - 1):
            x, z, d = env.pose()
            if follower.k >= len(dense) - 2 and follower.remaining((x, z)) < L.FORWARD_STEP:
                break
            obs, _, term, trunc, info = env.step(follower.act((x, z), d))
            frames.append(state_of(obs))
            pos.append(info["pos"])
            if term or trunc:
                break
    finally:
        env.close()
    return np.stack(frames).astype(np.uint8), np.asarray(pos)
