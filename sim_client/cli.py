"""``sim-client``: collect data, draw it, write demos, evaluate a planner, record trajectories, open the studio."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


MAP_HELP = ("a world built from a map (--env maze): a map file (# wall, . open, S start, G goal, "
            "'target NAME: x,y ...'; docs/mazes.md) or a named layout (umaze, medium, large)")


def _configure(args) -> None:
    """``--map``: build the world from the map before anything asks for it."""
    if getattr(args, "map", None):
        from sim_client.worlds import configure_world

        configure_world(args.env, args.map)


def _collect(args) -> int:
    _configure(args)
    if args.expert:
        from sim_client.data import collect_expert_to_minari

        if not args.variant:
            raise ValueError("--expert needs --variant TARGET (the target world the expert drives in)")
        meta = collect_expert_to_minari(args.env, args.variant, Path(args.out), args.episodes, args.seed,
                                        progress=not args.quiet)
        print(f"wrote {meta['n_steps']} expert steps ({meta['n_episodes']} episodes) in {args.env}/{args.variant} "
              f"to {args.out} in {meta['total_seconds']:.1f} s")
        return 0
    from sim_client.data import collect_to_minari

    meta = collect_to_minari(args.env, Path(args.out), args.steps, args.seed, progress=not args.quiet,
                             workers=args.workers, ray=args.ray, ray_cpus=args.ray_cpus)
    print(f"wrote {meta['n_steps']} steps ({meta['n_episodes']} stored chunks) to {args.out} "
          f"in {meta['total_seconds']:.1f} s (simulation {meta['collect_seconds']:.1f} s)")
    return 0


def _show_data(args) -> int:
    from shared.dataset import load_offline
    from sim_client.worlds import get_world

    data = load_offline(args.data)
    if "world" not in data.meta:
        raise ValueError(f"{args.data}: the dataset does not say which world it comes from ('world' in its metadata)")
    world = get_world(data.meta["world"])
    if data.meta.get("world_source") and world.configure is not None:     # e.g. a maze's map
        from sim_client.worlds import configure_world

        world = configure_world(world.name, data.meta["world_source"])
    out = Path(args.out or Path(args.data) / "dataset.png")
    if world.show_data is None:
        raise ValueError(f"{world.name} has no dataset picture")
    info = world.show_data(data.observations, out)
    print(json.dumps({"png": str(out), **info}))
    return 0


def _demo(args) -> int:
    from sim_client.demos import builtin_demo, save_demo

    from sim_client.worlds import get_world

    _configure(args)
    demo = builtin_demo(args.env, args.target, seed=args.seed)
    world = get_world(args.env)
    path = world.save_demo(args.out, demo) if world.save_demo is not None else save_demo(args.out, demo)
    print(f"wrote a {len(demo)}-point observation-only demo of {args.env}/{args.target} to {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from shared.cliargs import HelpFormatter
    from sim_client.worlds import world_names

    worlds = world_names()
    p = argparse.ArgumentParser(prog="sim-client", description=__doc__, formatter_class=HelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)

    c = sub.add_parser("collect", help="collect an offline dataset in a source world (Minari format)",
                       formatter_class=HelpFormatter)
    c.add_argument("--env", choices=worlds, required=True, help="the world")
    c.add_argument("--steps", type=int, default=200_000, help="steps to collect")
    c.add_argument("--seed", type=int, default=0, help="the collector's seed")
    c.add_argument("--out", required=True, help="dataset folder to create (replaced if it exists)")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.add_argument("--expert", action="store_true",
                   help="instead: action-labelled episodes of the world's scripted expert in --variant (BC_ta, DARA)")
    c.add_argument("--variant", help="with --expert: the target world, e.g. T1")
    c.add_argument("--episodes", type=int, default=20, help="with --expert: episodes")
    c.add_argument("--workers", type=int, default=1,
                   help="collect in N parts (part k: seed + 1000003*k), N local processes, merged into one dataset")
    c.add_argument("--map", help=MAP_HELP)
    from sim_client.cluster import add_ray_arguments

    add_ray_arguments(c, "collection parts (--workers N of them: the same dataset as locally)")
    c.set_defaults(func=_collect)

    s = sub.add_parser("show-data", help="draw a dataset (PNG) and count sub-trajectories per route",
                       formatter_class=HelpFormatter)
    s.add_argument("--data", required=True, help="a dataset folder (sim-client collect --out)")
    s.add_argument("--out", help="PNG path (default DATA/dataset.png)")
    s.set_defaults(func=_show_data)

    d = sub.add_parser("demo", help="write one observation-only demonstration in a target world",
                       formatter_class=HelpFormatter)
    d.add_argument("--env", choices=worlds, required=True, help="the world")
    d.add_argument("--target", required=True,
                   help="one of the world's targets (its spec's 'targets'), or Source where the world has a source demo")
    d.add_argument("--seed", type=int, default=0, help="the demo's seed")
    d.add_argument("--out", required=True, help=".csv/.txt, .json or .npy")
    d.add_argument("--map", help=MAP_HELP)
    d.set_defaults(func=_demo)

    from sim_client import evaluate, recorder, results, studio

    evaluate.add_parser(sub)
    recorder.add_parser(sub)
    results.add_parser(sub)
    studio.add_parser(sub)
    return p


def main(argv=None) -> int:
    from sim_client.cluster import TaskError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, KeyError, TaskError) as e:
        print(f"sim-client {args.cmd}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
