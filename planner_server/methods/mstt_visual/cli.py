"""``python -m planner_server.methods.mstt_visual --data DIR --out DIR``: train MSTT on pixels from a
dataset written by the VisualNav collector, into an artifact folder (safetensors + JSON)."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def add_train_arguments(p) -> None:
    p.add_argument("--tiny", action="store_true", help="tiny settings (tests)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a setting, e.g. tokenizer.codebook_size=64")


def train_from_data(args, spec, data, world_preset=None) -> dict:
    """``Method.train``: ``args`` as ``mstt-train`` parses them (``out``, ``data``, ``tiny``, ``seed``,
    ``threads``, ``quiet`` and ``overrides`` = {"section.field": value} or ``set`` items)."""
    import torch

    from planner_server import artifacts as art
    from planner_server.methods.mstt_visual.planner import METHOD_NAME
    from planner_server.methods.mstt_visual.train import VisualConfig, tiny_config, train_all
    from shared.overrides import parse_overrides

    torch.set_num_threads(max(1, int(getattr(args, "threads", 1) or 1)))
    cfg = tiny_config() if getattr(args, "tiny", False) else VisualConfig()
    cfg.seed = int(getattr(args, "seed", 0) or 0)
    cfg.horizon = spec.horizon
    cfg.gamma = spec.gamma
    overrides = dict(world_preset or {})
    overrides.update(getattr(args, "overrides", None) or parse_overrides(getattr(args, "set", None)))
    for key, val in overrides.items():
        cfg.set(key, val)
    if not hasattr(data, "rewards"):
        data.rewards = dataset_rewards(args.data, data)
    if not spec.obs_shape:
        raise ValueError(f"{METHOD_NAME} needs an image world (WorldSpec.obs_shape), {spec.name} has none")
    show = not getattr(args, "quiet", False)
    t0 = time.perf_counter()
    out = train_all(data.observations, data.actions, data.rewards, data.valid, cfg, progress=show,
                    log=(lambda s: print(s, file=sys.stderr)) if show else None)
    out["timings"]["total_s"] = round(time.perf_counter() - t0, 2)
    config = {"method": METHOD_NAME, "spec": spec.to_dict(), "config": cfg.to_dict(),
              "stats": out["stats"], "timings": out["timings"]}
    path = art.write_artifacts(Path(args.out), config, out["tensors"],
                               manifest_extra={"dataset_id": data.meta.get("dataset_id"),
                                               "dataset_sha256": data.meta.get("content_sha256"),
                                               "seed": cfg.seed, "method": METHOD_NAME})
    return {"out": str(path), "timings": out["timings"], "stats": out["stats"]}


def load_dataset(path):
    """The dataset's frames, one-hot actions, rewards and valid flags, and its WorldSpec."""
    import minari  # noqa: F401  (fails early with a clear message when absent)

    from shared.dataset import load_offline
    from shared.specs import WorldSpec

    data = load_offline(path)
    if "spec" not in data.meta:
        raise ValueError(f"{path}: the dataset's mstt_dataset.json carries no WorldSpec ('spec')")
    spec = WorldSpec.from_dict(data.meta["spec"])
    data.rewards = dataset_rewards(path, data)
    return spec, data


def dataset_rewards(path, data) -> np.ndarray:
    """Rewards of the contiguous stream (load_offline keeps observations and actions only)."""
    import os

    import minari

    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        ds = minari.load_dataset(data.meta["dataset_id"])
        r = np.concatenate([np.asarray(ep.rewards, np.float64) for ep in ds.iterate_episodes()])
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old
    if len(r) != data.n_steps:
        raise ValueError(f"{path}: {len(r)} rewards for {data.n_steps} steps (the chunks are not contiguous)")
    return r


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m planner_server.methods.mstt_visual", description=__doc__)
    p.add_argument("--data", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--quiet", action="store_true")
    add_train_arguments(p)
    args = p.parse_args(argv)
    try:
        spec, data = load_dataset(args.data)
        res = train_from_data(args, spec, data, data.meta.get("train_presets", {}).get("mstt_visual"))
    except (ValueError, FileNotFoundError) as e:
        print(f"mstt_visual: error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
