"""``mstt-train``: train a method on an offline dataset from ``sim-client collect`` into an artifact
folder (safetensors + config.json + manifest.json).

The dataset carries its world's spec and training presets (``mstt_dataset.json``), so any world
trains without the simulator installed. ``--method`` picks the method (default ``mstt``); each
method adds its own flags (``mstt-train --method NAME --help``); ``--print-config`` prints the
resolved training configuration (defaults, the world's preset, ``--tiny``, ``--set``) and exits.
"""
from __future__ import annotations

import argparse
import json
import sys
from typing import Optional, Tuple

from planner_server.methods import get_method, method_names
from shared.dataset import load_offline, read_meta
from shared.specs import WorldSpec


class _Help(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    pass


def dataset_world(meta: dict, env: Optional[str], method: str) -> Tuple[WorldSpec, dict]:
    """The dataset's world spec and the method's preset for that world (from the dataset's metadata;
    a dataset written before they were stored there is looked up in the world registry)."""
    world = meta.get("world")
    if env and world and env != world:
        raise ValueError(f"--env {env} but the dataset comes from world {world!r}")
    if "spec" in meta:
        return WorldSpec.from_dict(meta["spec"]), dict(meta.get("train_presets", {}).get(method, {}))
    name = env or world
    if not name:
        raise ValueError("the dataset does not say which world it comes from: pass --env")
    try:
        from sim_client.worlds import get_world
    except ImportError:
        raise ValueError("the dataset predates stored specs and the sim side is not installed: "
                         "re-collect it with 'sim-client collect'") from None
    w = get_world(name)
    return w.spec, dict(w.train_presets.get(method, {}))


def build_parser(method: str = "mstt") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mstt-train", description=__doc__, formatter_class=_Help)
    p.add_argument("--method", default="mstt", choices=method_names(), help="the method to train")
    p.add_argument("--env", help="the dataset's world (checked against the dataset; optional)")
    p.add_argument("--data", help="dataset folder from 'sim-client collect' (required unless --print-config --env ENV)")
    p.add_argument("--out", help="artifact folder to write (required unless --print-config)")
    p.add_argument("--tiny", action="store_true", help="tiny configuration (tests: seconds)")
    p.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE", default=[], dest="set",
                   help="override one config field, e.g. --set critic.steps=2000 (repeatable)")
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (1: two spinning OpenMP pools on 2 shared cores are far slower)")
    p.add_argument("--device", default="cpu",
                   help="cpu (the tested path), cuda, cuda:N or auto (CUDA when torch sees one); "
                        "the artifacts are the same format and load on either")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--print-config", action="store_true",
                   help="print the resolved training configuration as JSON and exit (trains nothing)")
    m = get_method(method)
    if m.add_arguments is not None:
        m.add_arguments(p.add_argument_group(f"{method} options"))
    return p


def main(argv=None) -> int:
    from planner_server.artifacts import ArtifactError
    from planner_server.devices import DeviceError, resolve_device
    from shared.overrides import parse_overrides

    argv = list(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--method", default="mstt")
    known, _ = pre.parse_known_args(argv)
    if known.method not in method_names():
        print(f"mstt-train: error: unknown method {known.method!r}; known: {', '.join(method_names())}", file=sys.stderr)
        return 2
    args = build_parser(known.method).parse_args(argv)
    try:
        import torch

        torch.set_num_threads(max(1, args.threads))
        args.device = resolve_device(args.device)
        method = get_method(args.method)
        if args.device.split(":")[0] not in method.train_devices:
            raise DeviceError(f"method {args.method!r} trains on {' or '.join(method.train_devices)} only, "
                              f"not {args.device!r}")
        args.overrides = parse_overrides(args.set)
        if args.data is None:
            if not (args.print_config and args.env):
                raise ValueError("--data DIR is required (a dataset folder from 'sim-client collect'); "
                                 "only --print-config --env ENV goes without one")
            from sim_client.worlds import get_world

            w = get_world(args.env)
            spec, world_preset = w.spec, dict(w.train_presets.get(args.method, {}))
        else:
            spec, world_preset = dataset_world(read_meta(args.data), args.env, args.method)
        if args.print_config:
            if method.config is None:
                raise ValueError(f"method {args.method!r} does not describe its configuration")
            print(json.dumps({"method": args.method, "env": spec.name,
                              "config": method.config(args, spec, world_preset)}, indent=2, sort_keys=True))
            return 0
        if not args.out:
            raise ValueError("--out DIR is required (the artifact folder to write)")
        data = load_offline(args.data)
        summary = method.train(args, spec, data, world_preset)
    except (ValueError, FileNotFoundError, ArtifactError) as e:
        print(f"mstt-train: error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
