"""``python -m sim_client.worlds.visualnav {collect,demo,eval}``: the VisualNav jobs, runnable
before the generic ``sim-client`` CLI asks the world registry (then ``sim-client collect --env
visualnav`` etc. do the same through ``WORLD``)."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _collect(args) -> int:
    from sim_client.data import write_minari
    from sim_client.worlds.visualnav import DATASET_ID, ENV_IDS, WORLD

    WORLD.register()
    t0 = time.perf_counter()
    stream, meta = WORLD.collect(steps=args.steps, seed=args.seed, progress=not args.quiet)
    meta["collect_seconds"] = round(time.perf_counter() - t0, 3)
    write_minari(Path(args.out), DATASET_ID, ENV_IDS["Source"], stream, WORLD.obs_builder, meta["chunk"], meta,
                 WORLD.description)
    print(f"wrote {args.steps} steps to {args.out} in {time.perf_counter() - t0:.1f} s "
          f"(simulation {meta['collect_seconds']:.1f} s; {meta['goals_reached']} goals reached)")
    if args.png:
        from sim_client.worlds.visualnav.plots import show_data

        info = show_data(stream["positions"], Path(args.out) / "dataset.png")
        print(json.dumps(info))
    return 0


def _demo(args) -> int:
    from sim_client.worlds.visualnav.demo import filmstrip, record_demo, save_demo

    frames, _ = record_demo(args.target, seed=args.seed)
    path = save_demo(args.out, frames)
    msg = f"wrote a {len(frames)}-frame image demo of visualnav/{args.target} to {path}"
    if args.filmstrip:
        msg += f"; filmstrip {filmstrip(frames, args.filmstrip)}"
    print(msg)
    return 0


def _eval(args) -> int:
    from sim_client.worlds.visualnav.evaluate import main_eval

    return main_eval(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim_client.worlds.visualnav", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="collect the Source dataset (Minari, uint8 frames)")
    c.add_argument("--steps", type=int, default=5000)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--out", required=True)
    c.add_argument("--png", action="store_true", help="also draw DATA/dataset.png")
    c.add_argument("--quiet", action="store_true")
    c.set_defaults(func=_collect)
    d = sub.add_parser("demo", help="record the built-in image demo of a target")
    d.add_argument("--target", default="Target")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", required=True, help=".npy or a folder (PNG frames)")
    d.add_argument("--filmstrip", help="also write this PNG filmstrip")
    d.set_defaults(func=_demo)
    try:
        from sim_client.worlds.visualnav.evaluate import add_eval_arguments
    except ImportError:
        pass
    else:
        e = sub.add_parser("eval", help="evaluate a planner on a target (in-process or over Zenoh)")
        add_eval_arguments(e)
        e.set_defaults(func=_eval)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, KeyError, RuntimeError) as e:
        print(f"visualnav {args.cmd}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
