"""DARA's planner: the IQL policy, one action per call (no mask)."""
from __future__ import annotations

from pathlib import Path

import torch

from planner_server import artifacts as art
from planner_server.components.config import plan_overrides
from planner_server.components.nn import relu_mlp
from planner_server.components.normalize import Normalizer
from planner_server.components.reactive import ReactivePlanner
from planner_server.methods.dara.config import DARAConfig
from shared.specs import WorldSpec


def load(path, overrides=None) -> ReactivePlanner:
    cfg_all, t, manifest = art.read_method_artifacts(path, "dara", ["policy", "critic", "classifiers"])
    spec = WorldSpec.from_dict(cfg_all["spec"])
    cfg = plan_overrides(DARAConfig.from_dict(cfg_all["dara"]), overrides, fields=())
    pi = art.load_weights(relu_mlp(spec.state_dim, cfg.hidden, cfg.depth, spec.action_dim), t["policy"], "model",
                          path).eval()
    s_norm = Normalizer.from_state(t["policy"], "norm.state")
    return ReactivePlanner(spec, "dara", lambda s: torch.tanh(pi(s_norm(s))),
                           manifest_hash=art.manifest_hash(Path(path)), manifest=manifest, path=Path(path),
                           info_extra={"target": manifest.get("target")})
