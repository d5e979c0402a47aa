"""How well a demo's mask separates the routes of a maze world: leak and coverage over the
dataset's windows.

leak     = share of dataset windows that touch a blocked cell of the target whose token the mask admits
coverage = share of dataset windows that stay within 0.35 of the target's route whose token the mask admits

    python benchmarks/mask_quality.py --artifacts DIR --data DATA [--speeds 0.5,1,1.5]

The world is the artifacts' (a maze world: maze2d, maze2d_large, or maze with the dataset's map).
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from planner_server.methods.mstt.planner import load_planner
from planner_server.methods.mstt.train.common import Windows
from planner_server.methods.mstt.train.tokenizer import encode_all
from shared.dataset import load_offline
from sim_client.demos import builtin_demo, polyline
from sim_client.worlds.maze.layout import cell_of, corners
from sim_client.worlds.maze.world import layout_of


def dist_to_polyline(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    """(N, 2) points -> (N,) distance to the polyline."""
    best = np.full(len(p), np.inf)
    for a, b in zip(line[:-1], line[1:]):
        ab = b - a
        t = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
        best = np.minimum(best, np.linalg.norm(p - (a + t[:, None] * ab), axis=1))
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--artifacts", required=True, help="an MSTT artifact folder of a maze world")
    ap.add_argument("--data", required=True, help="the dataset it was trained on")
    ap.add_argument("--speeds", default="0.5,1.0,1.5", help="hand-drawn demo spacing as multiples of data speed")
    args = ap.parse_args(argv)
    p = load_planner(args.artifacts)
    data = load_offline(args.data)
    env = p.spec.name
    if data.meta.get("world_source"):
        from sim_client.worlds import configure_world

        configure_world(env, data.meta["world_source"])
    layout = layout_of(env)
    win = Windows.from_data(data, p.spec, p.spec.horizon)
    tokens = encode_all(p.tokenizer, win, p.tok_norm).numpy()
    xy = win.obs_windows(win.starts)[..., :2].numpy()                     # (M, H, 2)
    cells = cell_of(xy)
    out, masks = {}, {}
    for target in layout.targets:
        blocked = np.zeros(len(xy), bool)
        for c in layout.blocked(target):
            blocked |= (cells == np.asarray(c)).all(-1).any(-1)
        line = np.asarray(corners(layout.route(target)), float)
        on_route = dist_to_polyline(xy.reshape(-1, 2), line).reshape(len(xy), -1).max(1) < 0.35
        demos = {"controller": builtin_demo(env, target)}
        for f in [float(v) for v in args.speeds.split(",")]:
            demos[f"drawn x{f:g}"] = polyline(line, p.data_speed * f)
        out[target] = {}
        for name, demo in demos.items():
            m = p.infer_mask(demo)
            adm = m[tokens]
            out[target][name] = {"tokens": int(m.sum()), "leak": float(adm[blocked].mean()) if blocked.any() else None,
                                 "coverage": float(adm[on_route].mean()) if on_route.any() else None}
        masks[target] = p.infer_mask(demos["controller"])
    overlap = {f"{a}&{b}": int((masks[a] & masks[b]).sum()) for a in masks for b in masks if a < b}
    print(json.dumps({"env": env, "codebook_used": int(len(np.unique(tokens))), "codebook_size": p.codebook_size,
                      "masks": out, "shared_tokens_between_route_masks": overlap}, indent=1))


if __name__ == "__main__":
    main()
