"""VisualNav MSTT on two CPU paths: log every decision, compare two logs, add pixel retrieval to old artifacts.

    # one log per kernel path (set the variables before Python starts; which ones change what: docs/visualnav.md)
    python benchmarks/visualnav_paths.py decisions --episodes 10 --out native.npz
    NPY_DISABLE_CPU_FEATURES=X86_V3 python benchmarks/visualnav_paths.py decisions --episodes 10 --out v2.npz
    python benchmarks/visualnav_paths.py compare native.npz v2.npz      # first diverging decision per episode
    # an artifact folder trained before the frames component: the same weights plus the start frames
    python benchmarks/visualnav_paths.py add-frames --src planner_server/embedded/visualnav --data DATA --out DIR

A log holds, per decision, the state frame's hash, its latent, the 12 nearest options by the planner's own
retrieval distance (index, distance, feasible, Q) and the chosen option, so the first decision where two
paths part shows why (for the shipped latent planner: two options starting on the same frame, exactly as
near, ordered differently by numpy's argsort on AVX2 and on the X86_V2 baseline).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np


def _overrides(items):
    out = {}
    for s in items:
        k, _, v = s.partition("=")
        out[k.split(".", 1)[1] if k.startswith("plan.") else k] = v
    return out


def decisions(args) -> int:
    import torch
    from planner_server.methods import load_planner
    from planner_server.methods.mstt_visual.config import PIXEL_GRID
    from planner_server.methods.mstt_visual.model import coarser, pooled_frames
    from sim_client.demos import builtin_demo
    from sim_client.runner import make_world, run_episode

    torch.set_num_threads(1)
    pl = load_planner(args.artifacts, plan_overrides=_overrides(args.set))
    ctx = pl.encode_demo(builtin_demo("visualnav", args.target, seed=0))
    q_all = pl.values(ctx.mask)
    world = make_world("visualnav", args.target)
    rows = {k: [] for k in ("key", "z", "near", "nd", "nf", "nq", "chosen", "fh")}
    goals = []
    for ep in range(args.seed, args.seed + args.episodes):
        k = [0]

        def plan_fn(state, seed):
            out = pl.plan_batch(np.asarray(state)[None], [ctx], seeds=[seed])[0]
            z = pl.latents(np.asarray(state)[None])[0]
            if pl.config.plan.retrieval == "pixels":
                q = coarser(pooled_frames(np.asarray(state).reshape(1, -1), PIXEL_GRID), PIXEL_GRID, pl.config.plan.pixel_grid)
                d = ((pl.pix - q) ** 2).sum(1).astype(np.float64)
            else:
                d = ((z - pl.z_start) ** 2).sum(1)
            o = np.argsort(d, kind="stable")[:12]
            rows["key"].append((ep, k[0]))
            rows["z"].append(z)
            rows["near"].append(o)
            rows["nd"].append(d[o])
            rows["nf"].append(ctx.mask[pl.tokens[o]])
            rows["nq"].append(q_all[o])
            rows["chosen"].append(out["diagnostics"]["option_index"])
            rows["fh"].append(hashlib.sha256(np.asarray(state).tobytes()).hexdigest()[:16])
            k[0] += 1
            return out

        rec = run_episode("visualnav", args.target, plan_fn, seed=ep, world=world, replan_every=pl.info().replan_every)
        goals.append(bool(rec["goal"]))
    np.savez(args.out, **{k: np.asarray(v) for k, v in rows.items()}, goal=np.asarray(goals), goal_ep0=args.seed)
    print(json.dumps({"out": args.out, "goal": float(np.mean(goals)), "episodes": args.episodes,
                      "aten": torch.backends.cpu.get_cpu_capability(), "retrieval": pl.config.plan.retrieval,
                      "ties": pl.config.plan.ties}))
    return 0


def compare(args) -> int:
    A, B = (np.load(f, allow_pickle=False) for f in (args.a, args.b))
    same = 0
    for ep in np.unique(A["key"][:, 0]):
        ia = np.nonzero(A["key"][:, 0] == ep)[0]
        ib = np.nonzero(B["key"][:, 0] == ep)[0]
        if len(ib) == 0:
            continue
        n = min(len(ia), len(ib))
        diff = np.nonzero(A["chosen"][ia[:n]] != B["chosen"][ib[:n]])[0]
        ga, gb = (R["goal"][ep - int(R["goal_ep0"])] for R in (A, B))
        if len(diff) == 0 and len(ia) == len(ib):
            same += 1
            print(f"episode {ep}: identical, {len(ia)} decisions, goal {ga}/{gb}")
            continue
        j = int(diff[0]) if len(diff) else n
        print(f"episode {ep}: first different decision {j} of {len(ia)}/{len(ib)}, goal {ga}/{gb}")
        if j < n:
            x, y = ia[j], ib[j]
            print(f"   same frame: {A['fh'][x] == B['fh'][y]}, latent max|dz| {np.abs(A['z'][x] - B['z'][y]).max():.1e}, "
                  f"chosen {A['chosen'][x]} / {B['chosen'][y]}")
            for name, R, r in (("A", A, x), ("B", B, y)):
                print(f"   {name} nearest (option:distance:feasible:Q) " + " ".join(
                    f"{i}:{d:.6g}:{'F' if f else '-'}:{q:.4f}" for i, d, f, q in zip(R["near"][r], R["nd"][r], R["nf"][r], R["nq"][r])))
    print(f"{same} of {len(np.unique(A['key'][:, 0]))} episodes identical")
    return 0


def add_frames(args) -> int:
    import torch
    from safetensors.numpy import load_file
    from planner_server import artifacts as art
    from planner_server.methods.mstt_visual.config import PlanConfig
    from planner_server.methods.mstt_visual.train import frame_table
    from shared.dataset import load_offline

    src = Path(args.src)
    art.verify(src, required=("encoder", "tokenizer", "critic"))
    cfg = json.loads((src / "config.json").read_text())
    man = json.loads((src / "manifest.json").read_text())
    data = load_offline(args.data)
    if man.get("dataset_sha256") and data.meta.get("content_sha256") != man["dataset_sha256"]:
        print(f"error: {args.data} is not the dataset {src} was trained on (content sha256 differs)", file=sys.stderr)
        return 2
    tensors = {c: {k: torch.as_tensor(v) for k, v in load_file(str(src / f"{c}.safetensors")).items()}
               for c in ("encoder", "tokenizer", "critic")}
    frames = np.ascontiguousarray(data.observations).reshape(len(data.observations), -1)
    tensors["frames"] = {k: torch.as_tensor(v) for k, v in
                         frame_table(frames, tensors["critic"]["starts"].numpy()).items()}
    if not args.keep_plan:     # the plan settings measured with pixel retrieval (PlanConfig's defaults)
        new = PlanConfig().to_dict()
        cfg["config"]["plan"] = {**cfg["config"]["plan"], **{k: new[k] for k in (
            "select", "k_feasible", "reach", "temperature", "ties", "pool_ties", "retrieval", "pixel_grid")}}
    keep = {k: man[k] for k in ("dataset_id", "dataset_sha256", "seed", "method") if k in man}
    art.write_artifacts(Path(args.out), cfg, tensors, manifest_extra=keep)
    print(f"wrote {args.out}: frames {tuple(tensors['frames']['pix'].shape)}, the other files' weights unchanged")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("decisions", help="run episodes and log every decision")
    d.add_argument("--artifacts", default="planner_server/embedded/visualnav", help="mstt_visual artifact folder")
    d.add_argument("--target", default="Target", help="VisualNav target (and its built-in demo)")
    d.add_argument("--episodes", type=int, default=10, help="episodes (seeds SEED, SEED+1, ...)")
    d.add_argument("--seed", type=int, default=0, help="first episode seed")
    d.add_argument("--set", action="append", default=[], metavar="plan.FIELD=VALUE", help="a plan setting (repeatable)")
    d.add_argument("--out", required=True, help="the log (.npz, no pickle)")
    c = sub.add_parser("compare", help="where two decision logs part, episode by episode")
    c.add_argument("a", help="first log")
    c.add_argument("b", help="second log")
    f = sub.add_parser("add-frames", help="copy an artifact folder adding the frames component (pixel retrieval)")
    f.add_argument("--src", default="planner_server/embedded/visualnav", help="mstt_visual artifact folder")
    f.add_argument("--data", required=True, help="the dataset it was trained on (checked by content sha256)")
    f.add_argument("--out", required=True, help="new artifact folder")
    f.add_argument("--keep-plan", action="store_true", help="keep the source's plan settings (default: the current defaults)")
    args = ap.parse_args(argv)
    return {"decisions": decisions, "compare": compare, "add-frames": add_frames}[args.cmd](args)


if __name__ == "__main__":
    raise SystemExit(main())
