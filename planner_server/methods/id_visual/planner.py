"""The ID baseline's planner: follows the demo's frames (no mask; the demo's latents travel in its
context, so every request is answered from its own demo)."""
from __future__ import annotations

from pathlib import Path
from typing import List, Optional, Sequence

import numpy as np
import torch

from planner_server import artifacts as art
from planner_server.components.config import plan_overrides
from planner_server.components.frames import FrameEncoder, as_frames
from planner_server.methods.base import BasePlanner, DemoContext, PlannerInfo, check_contexts, no_goals, seed_list
from planner_server.methods.id_visual.config import IDConfig, IDPlanConfig
from planner_server.methods.id_visual.model import follow_demo
from shared.specs import WorldSpec

METHOD_NAME = "id_visual"
COMPONENTS = ("encoder",)


class IDPlanner(BasePlanner):
    def __init__(self, spec: WorldSpec, enc: FrameEncoder, plan: IDPlanConfig, manifest_hash: str = "",
                 manifest: Optional[dict] = None):
        self.spec, self.encoder, self.plan_cfg = spec, enc.eval(), plan
        self.manifest_hash, self.manifest = manifest_hash, manifest or {}

    @property
    def lookahead(self) -> int:
        return self.plan_cfg.lookahead

    def info(self) -> PlannerInfo:
        return PlannerInfo(spec=self.spec, method=METHOD_NAME, manifest_hash=self.manifest_hash, codebook_size=1,
                           needs_mask=False, needs_demo=True, execution="open_loop", replan_every=1,
                           option_obs_dim=int(self.encoder.latent_dim),
                           extra={"option_obs": "latent", "lookahead": self.plan_cfg.lookahead,
                                  "temperature": self.plan_cfg.temperature,
                                  "dataset_id": self.manifest.get("dataset_id")})

    def _z(self, frames) -> np.ndarray:
        with torch.no_grad():
            return self.encoder(torch.as_tensor(as_frames(frames, self.spec.state_dim))).numpy()

    def encode_demo(self, demo) -> DemoContext:
        a = np.asarray(demo)
        if a.ndim < 2 or len(a) < 2 or a[0].size != self.spec.state_dim:
            raise ValueError(f"demo must be (T >= 2, {self.spec.state_dim}) pixels (or (T, 64, 64, 3)), "
                             f"got {tuple(a.shape)}")
        return DemoContext(mask=np.ones(1, bool), n_windows=len(a), data=self._z(a))

    def plan_batch(self, states, contexts, seeds: Optional[Sequence] = None, n_candidates: Optional[int] = None,
                   goals=None, candidates: bool = False) -> List[dict]:
        no_goals(goals, METHOD_NAME)
        z = self._z(states)
        contexts = check_contexts(contexts, len(z), 1)
        H = self.spec.horizon
        seeds = seed_list(seeds, len(z))
        outs = []
        for b in range(len(z)):
            if contexts[b].data is None:
                raise ValueError("id_visual follows the demo's frames: give it the demo")
            j, a, tgt, logit = follow_demo(self.encoder, z[b], contexts[b].data, self.plan_cfg.lookahead,
                                           self.plan_cfg.temperature, seeds[b])
            acts = np.zeros((H, self.spec.action_dim), np.float32)
            acts[:, a] = 1.0
            outs.append({"observations": np.repeat(tgt[None].astype(np.float32), H, 0), "actions": acts,
                         "token": j, "q": logit, "n_feasible": 1, "fallback": None,
                         "diagnostics": {"demo_index": j}})
        return outs


def load(path, overrides: Optional[dict] = None) -> IDPlanner:
    path = Path(path)
    cfg_all, tensors, manifest = art.read_method_artifacts(path, METHOD_NAME, COMPONENTS)
    cfg = IDConfig.from_dict({"encoder": cfg_all["encoder"], "plan": cfg_all.get("plan", {})})
    cfg = plan_overrides(cfg, overrides, fields=("lookahead", "temperature"))
    enc = art.load_weights(FrameEncoder(cfg.encoder.latent_dim, cfg.encoder.width), tensors["encoder"], "model", path)
    return IDPlanner(WorldSpec.from_dict(cfg_all["spec"]), enc, cfg.plan, manifest_hash=art.manifest_hash(path),
                     manifest=manifest)
