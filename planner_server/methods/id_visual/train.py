"""Training of the ID baseline (``mstt-train --method id_visual``): the frame encoder with its
inverse-dynamics head, on the source data's frames and actions."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from planner_server import artifacts as art
from planner_server.components.config import resolve
from planner_server.components.frames import train_encoder
from planner_server.methods.id_visual.config import IDConfig

METHOD_NAME = "id_visual"


def train(args, spec, data, world_preset=None) -> dict:
    torch.set_num_threads(max(1, int(getattr(args, "threads", 1) or 1)))
    cfg = resolve(IDConfig, args, world_preset)
    seed = int(getattr(args, "seed", 0) or 0)
    t0 = time.perf_counter()
    frames = np.ascontiguousarray(data.observations, dtype=np.uint8)
    enc, stats = train_encoder(frames, np.asarray(data.actions).argmax(1), data.valid, cfg.encoder, seed,
                               progress=not getattr(args, "quiet", False))
    secs = round(time.perf_counter() - t0, 2)
    config = {"method": METHOD_NAME, "spec": spec.to_dict(), **cfg.to_dict(),
              "stats": {"encoder": stats}, "timings": {"encoder_s": secs}}
    path = art.write_artifacts(Path(args.out), config, {"encoder": art.prefixed("model", enc.state_dict())},
                               manifest_extra={"dataset_id": data.meta.get("dataset_id"),
                                               "dataset_sha256": data.meta.get("content_sha256"), "seed": seed,
                                               "method": METHOD_NAME})
    return {"out": str(path), "timings": {"encoder_s": secs}, "stats": stats}
