"""``sim-client eval --video DIR``: one animated GIF per episode, drawn from the world's geometry with
the studio's overlays (``sim_client/scene.py``): the demo, the trail so far, the option being
executed and, where the planner sent them, the other candidates of that decision coloured feasible
or rejected by the mask; an image world's first-person frame beside the map. Pillow only."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import numpy as np

from sim_client.scene import ViewRenderer, positions, side_by_side
from sim_client.worlds import get_world

MAX_FRAMES = 120          # frames per animation (steps are skipped evenly beyond that)
FRAME_MS = 60


def _candidate_paths(geometry: dict, cands) -> list:
    if not isinstance(cands, dict) or "observations" not in cands:
        return []
    feas = np.asarray(cands.get("feasible", np.ones(len(cands["observations"]), bool)), dtype=bool)
    out = []
    for obs, f in zip(np.asarray(cands["observations"]), feas):
        p = positions(geometry, obs)
        if p is None:
            return []
        out.append((p, bool(f)))
    return out


def episode_frames(env: str, target: str, rec: dict, demo: Optional[np.ndarray] = None, width: int = 320,
                   max_frames: int = MAX_FRAMES) -> list:
    """The animation's frames (Pillow images) of one episode record (``run_episode``'s)."""
    world = get_world(env)
    if world.geometry is None:
        raise ValueError(f"{env} has no geometry to draw (World.geometry)")
    g = world.geometry(target)
    dims = len(g["dims"])
    views = [ViewRenderer(g, i, width=width) for i in range(len(g["views"]))]
    states = np.asarray(rec["states"])
    trail = positions(g, states, rec.get("info"))
    demo_pts = None
    if demo is not None and g.get("demo") == "positions":
        d = np.asarray(demo)
        demo_pts = d if d.ndim == 2 and d.shape[1] == dims else None
    options = []
    for o in rec.get("options", []):
        p = positions(g, np.asarray(o))
        options.append(p if p is not None and p.shape[1] == dims else None)
    cands = list(rec.get("candidates") or [])
    plan_t = list(rec.get("plan_t", []))
    rewards = np.concatenate([[0.0], np.cumsum(np.asarray(rec.get("rewards", []), dtype=np.float64))])
    shape = world.spec.obs_shape if len(world.spec.obs_shape or ()) == 3 else None
    n = len(states) - 1
    stride = max(1, math.ceil(n / max(1, max_frames - 1)))
    times = list(range(0, n + 1, stride))
    if times[-1] != n:
        times.append(n)
    goal_step = rec.get("steps") if rec.get("goal") else None
    frames = []
    for t in times:
        k = max([i for i, pt in enumerate(plan_t) if pt <= t] or [0])
        option = options[k] if k < len(options) else None
        paths = _candidate_paths(g, cands[k]) if k < len(cands) else []
        title = f"{target} seed {rec.get('seed')}  step {t}  return {rewards[min(t, len(rewards) - 1)]:.1f}"
        if goal_step is not None and t >= goal_step:
            title += "  goal reached"
        if rec.get("failed") and t == n:
            title += "  failed"
        pics = [v.frame(demo=demo_pts, trail=None if trail is None else trail[:t + 1], option=option,
                        candidates=paths, title=title if i == 0 else "") for i, v in enumerate(views)]
        if shape is not None and states.ndim == 2 and states.shape[1] == int(np.prod(shape)):
            from PIL import Image

            fp = Image.fromarray(np.asarray(states[t], dtype=np.uint8).reshape(shape)).convert("RGBA")
            side = pics[0].size[1]
            pics.append(fp.resize((side, side), Image.NEAREST))
        frames.append(side_by_side(pics).convert("RGB"))
    return frames


def write_episode_gif(env: str, target: str, rec: dict, out, demo: Optional[np.ndarray] = None,
                      width: int = 320, max_frames: int = MAX_FRAMES, frame_ms: int = FRAME_MS) -> Path:
    """One GIF of one episode (the last frame held a second)."""
    frames = episode_frames(env, target, rec, demo=demo, width=width, max_frames=max_frames)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    durations = [frame_ms] * (len(frames) - 1) + [1000]
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=durations, loop=0)
    return out
