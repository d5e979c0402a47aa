"""Demo files as the planner side reads them (``mstt-train --demo FILE`` for the demo-tuned
baselines), without importing the simulator package: positions (``sim-client demo``: text rows,
``.json`` or ``.npy``) and image demos (``.npy`` frames or a folder of PNG frames)."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from planner_server.components.frames import as_frames
from shared.specs import WorldSpec


def read_demo(path, spec: WorldSpec) -> np.ndarray:
    """An observation-only demo file of positions -> (T >= 2, skill_dim) float64."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such demo file")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        arr = np.load(path, allow_pickle=False)
    elif suffix == ".json":
        arr = json.loads(path.read_text())
    else:
        arr = [[float(v) for v in re.split(r"[,\s;]+", line.split("#", 1)[0].strip()) if v]
               for line in path.read_text().splitlines() if line.split("#", 1)[0].strip()]
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != spec.skill_dim or not np.isfinite(arr).all() or len(arr) < 2:
        raise ValueError(f"{path}: a demo is (T >= 2, {spec.skill_dim}) finite numbers, got {arr.shape}")
    return arr


def read_image_demo(path, state_dim: int) -> np.ndarray:
    """An image demo (``sim-client demo --env visualnav``): ``.npy`` (T, 64, 64, 3) uint8 (no pickle) or
    a folder of PNG frames in name order -> (T, state_dim) uint8."""
    p = Path(path)
    if p.is_dir():
        from PIL import Image

        files = sorted(f for f in p.iterdir() if f.suffix.lower() == ".png")
        if not files:
            raise ValueError(f"{p}: no PNG frames in this folder")
        a = np.stack([np.asarray(Image.open(f).convert("RGB")) for f in files])
    elif p.suffix.lower() == ".npy" and p.is_file():
        a = np.load(p, allow_pickle=False)
    else:
        raise ValueError(f"{p}: an image demo is an existing .npy file or a folder of PNG frames")
    if a.dtype != np.uint8 or len(a) < 2:
        raise ValueError(f"{p}: an image demo is at least 2 uint8 frames, got {a.dtype} {a.shape}")
    return as_frames(a, state_dim)
