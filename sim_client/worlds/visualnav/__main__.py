"""``python -m sim_client.worlds.visualnav demo``: the built-in image demo of any variant (Source
too, e.g. to measure what following the source route does in Target) as ``.npy`` or a PNG folder,
with an optional PNG filmstrip. Collection, training and evaluation go through the generic CLIs
(``sim-client collect|eval --env visualnav``, ``mstt-train --method mstt_visual``)."""
from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim_client.worlds.visualnav", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("demo", help="record the built-in image demo of a variant")
    d.add_argument("--target", default="Target", choices=["Source", "Target"])
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", required=True, help=".npy or a folder (PNG frames)")
    d.add_argument("--filmstrip", help="also write this PNG filmstrip")
    args = p.parse_args(argv)
    from sim_client.worlds.visualnav.demo import filmstrip, record_demo, save_demo

    try:
        frames, _ = record_demo(args.target, seed=args.seed)
        path = save_demo(args.out, frames)
    except (ValueError, RuntimeError) as e:
        print(f"visualnav demo: error: {e}", file=sys.stderr)
        return 2
    msg = f"wrote a {len(frames)}-frame image demo of visualnav/{args.target} to {path}"
    if args.filmstrip:
        msg += f"; filmstrip {filmstrip(frames, args.filmstrip)}"
    print(msg)
    return 0


if __name__ == "__main__":
    sys.exit(main())
