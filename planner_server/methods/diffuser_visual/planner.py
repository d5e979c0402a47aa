"""Diffuser on pixels: the planner (``diffuser_visual`` and ``diffuser_t_visual``)."""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import List, Optional

import numpy as np
import torch

from planner_server import artifacts as art
from planner_server.components.config import plan_overrides
from planner_server.components.frames import EncoderConfig, FrameEncoder, as_frames
from planner_server.components.reactive import mask_free_info
from planner_server.components.unet import GaussianDiffusion, Limits
from planner_server.methods.base import BasePlanner, DemoContext, PlannerInfo, check_contexts, no_goals, seed_list
from planner_server.methods.diffuser_visual.config import PLAN_FIELDS, VisualDiffuserConfig
from planner_server.methods.diffuser_visual.model import build
from shared.specs import WorldSpec

COMPONENTS = ("encoder", "diffuser")


class VisualDiffuserPlanner(BasePlanner):
    """Diffuser over frame latents behind the planner contract (``methods/base.py``).

    No mask (``info().needs_mask`` False, ``codebook_size`` 1, the context's mask ``[True]``); the
    goal is the demo's last frame, whose latent the planner keeps in the demo's context
    (``encode_demo``) and gets back with every plan. A plan's ``observations`` are the planned
    **latents** (H, d) (``info()["option_obs_dim"]``), ``actions`` one-hot rows (H, 3): the argmax of
    the planned action channels at each step.
    """

    codebook_size = 1

    def __init__(self, spec: WorldSpec, cfg: VisualDiffuserConfig, encoder: FrameEncoder, mean: np.ndarray,
                 std: np.ndarray, model: GaussianDiffusion, lim: Limits, method: str, manifest_hash: str = "",
                 manifest: Optional[dict] = None, path: Optional[Path] = None):
        self.world_spec, self.cfg = spec, cfg
        self.spec = dataclasses.replace(spec, horizon=cfg.horizon)      # a plan is H steps
        self.encoder, self.model, self.lim = encoder.eval(), model.eval(), lim
        self.mean, self.std = mean.astype(np.float32), std.astype(np.float32)
        self.latent_dim = int(encoder.latent_dim)
        self.method, self.manifest_hash, self.manifest, self.path = method, manifest_hash, manifest or {}, path

    def info(self) -> PlannerInfo:
        return mask_free_info(self.spec, self.method, self.manifest_hash, self.manifest, execution="open_loop", needs_demo=True,
                             replan_every=int(self.cfg.replan_every or self.cfg.horizon), option_obs_dim=self.latent_dim,
                             n_candidates=1, option_obs="latent", discrete_actions=True,
                             goal="the demo's last frame (its latent), inpainted at the plan's last step",
                             diffusion_horizon=self.cfg.horizon, actions_from=self.cfg.actions,
                             diffusion_steps=self.cfg.sample_steps or self.cfg.n_diffusion,
                             target=self.manifest.get("target"))

    def latents(self, frames) -> np.ndarray:
        a = as_frames(frames, self.world_spec.state_dim)
        with torch.no_grad():
            z = self.encoder(torch.as_tensor(a)).numpy()
        return (z - self.mean) / self.std

    def _check_demo(self, demo) -> np.ndarray:
        d = np.asarray(demo)
        if d.ndim < 2 or len(d) < 1 or d[0].size != self.world_spec.state_dim:
            raise ValueError(f"demo must be (T, {self.world_spec.state_dim}) pixels (or (T, 64, 64, 3)), "
                             f"got {tuple(d.shape)}")
        return d

    def encode_demo(self, demo) -> DemoContext:
        """No mask; the context keeps the goal the plans are inpainted with: the latent of the demo's
        last frame, (d,) float32."""
        d = self._check_demo(demo)
        return DemoContext(mask=np.ones(1, dtype=bool), n_windows=0,
                           data=self.latents(d[-1:])[0].astype(np.float32))

    @torch.no_grad()
    def plan_batch(self, states, contexts, seeds=None, n_candidates: Optional[int] = None, goals=None,
                   candidates: bool = False) -> List[dict]:
        t0 = time.perf_counter()
        no_goals(goals, self.method)
        z = torch.as_tensor(self.latents(states))
        B, A, H = len(z), self.spec.action_dim, self.cfg.horizon
        guides = [c.data for c in check_contexts(contexts, B, 1)]
        seeds = seed_list(seeds, B)
        out = []
        for i in range(B):
            if guides[i] is None:
                raise ValueError(f"{self.method} plans toward the demo's last frame: give it the demo "
                                 "(in sim-client eval: a target, or --demo FILE for the source world)")
            goal = torch.as_tensor(np.asarray(guides[i], dtype=np.float32)).reshape(-1)
            if goal.shape[0] != self.latent_dim:
                raise ValueError(f"guide has {goal.shape[0]} dims, the latents {self.latent_dim}")
            g = torch.Generator().manual_seed(int(seeds[i]) if seeds[i] is not None else 0)
            start_n = self.lim(torch.cat([torch.zeros(A), z[i]]))[A:]
            goal_n = self.lim(torch.cat([torch.zeros(A), goal]))[A:]
            x = self.model.sample((1, H, A + self.latent_dim), {0: start_n[None], H - 1: goal_n[None]},
                                  generator=g, n_steps=self.cfg.sample_steps or None)
            x = self.lim.inverse(x[0]).numpy()
            ids = x[:, :A].argmax(1)
            if self.cfg.actions == "inverse":          # the actions that take each planned latent to the next
                raw = torch.as_tensor(x[:, A:] * self.std + self.mean)
                ids[:-1] = self.encoder.inverse(torch.cat([raw[:-1], raw[1:]], 1)).argmax(1).numpy()
            acts = np.zeros((H, A), np.float32)
            acts[np.arange(H), ids] = 1.0
            out.append({"observations": x[:, A:].astype(np.float32), "actions": acts, "token": 0, "q": 0.0,
                        "n_feasible": 1, "fallback": None,
                        "diagnostics": {"rounds": 1, "n_sampled": 0, "batch_size": B,
                                        "goal_distance": float(np.linalg.norm(x[-1, A:] - goal.numpy()))}})
        dt = (time.perf_counter() - t0) * 1000
        for o in out:
            o["diagnostics"]["plan_ms"] = dt
        return out


def load(path, method: str, overrides: Optional[dict] = None) -> VisualDiffuserPlanner:
    cfg_all, t, manifest = art.read_method_artifacts(path, method, list(COMPONENTS))
    cfg = plan_overrides(VisualDiffuserConfig.from_dict(cfg_all["diffuser"]), overrides, fields=PLAN_FIELDS,
                         section="diffuser")
    spec = WorldSpec.from_dict(cfg_all["spec"])
    enc_cfg = EncoderConfig.from_dict(cfg_all["encoder"])
    enc = art.load_weights(FrameEncoder(enc_cfg.latent_dim, enc_cfg.width), t["encoder"], "model", path)
    model = build(cfg, spec.action_dim, enc_cfg.latent_dim)
    art.load_weights(model.net, t["diffuser"], "model", path)
    return VisualDiffuserPlanner(spec, cfg, enc, t["encoder"]["norm.mean"].numpy(), t["encoder"]["norm.std"].numpy(),
                                 model, Limits.from_state(t["diffuser"], "norm.traj"), method,
                                 art.manifest_hash(Path(path)), manifest, Path(path))
