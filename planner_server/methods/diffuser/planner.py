"""Diffuser's open-loop planner (the state Diffuser and Diffuser_t)."""
from __future__ import annotations

import time
from pathlib import Path
from typing import List, Optional

import numpy as np
import torch

from planner_server import artifacts as art
from planner_server.components.config import plan_overrides
from planner_server.components.reactive import mask_free, mask_free_info
from planner_server.components.unet import GaussianDiffusion, Limits
from planner_server.methods.base import BasePlanner, DemoContext, PlannerInfo, check_contexts, no_goals, seed_list
from planner_server.methods.diffuser.config import DiffuserConfig, tracking_kwargs
from planner_server.methods.diffuser.model import build, knot_index
from shared.specs import WorldSpec

PLAN_FIELDS = ("sample_steps", "tracking")     # the test-time settings (plan.FIELD) among the config's


class DiffuserPlanner(BasePlanner):
    """Open-loop Diffuser planning behind the planner contract.

    ``plan`` samples one trajectory of ``horizon`` steps from the state to the task goal (start and
    goal inpainted; the goal state is the goal position at zero velocity), interpolated from the
    knots to every step: ``observations`` (horizon, S) and ``actions`` (horizon, A). The runner follows
    it with the world's tracker at Diffuser's gains (``info()["tracking"]``); the plan is padded to the
    episode length with its last state (zero velocity), so, as in the original, the agent holds the
    last planned state once the diffused horizon is over. No mask.
    """

    codebook_size = 1

    def __init__(self, spec: WorldSpec, cfg: DiffuserConfig, model: GaussianDiffusion, lim: Limits, method: str,
                 manifest_hash: str, manifest: dict, path: Optional[Path] = None):
        self.world_spec, self.cfg, self.model, self.lim = spec, cfg, model.eval(), lim
        # a plan covers the whole episode: the diffused horizon, then its last (goal) state held
        self.plan_len = max(cfg.horizon, spec.episode_len)
        self.spec = spec.__class__(**{**spec.__dict__, "horizon": self.plan_len})
        self.method, self.manifest_hash, self.manifest, self.path = method, manifest_hash, manifest, path
        a, b = spec.skill_slice
        goal = torch.zeros(spec.state_dim)
        goal[a:b] = torch.tensor(spec.goal, dtype=torch.float32)
        self.goal_n = lim(torch.cat([torch.zeros(spec.action_dim), goal]))[spec.action_dim:]
        self.knot_t = knot_index(cfg).numpy()
        self._rng = torch.Generator().manual_seed(0)

    def info(self) -> PlannerInfo:
        return mask_free_info(self.spec, self.method, self.manifest_hash, self.manifest, execution="track",
                             replan_every=self.plan_len, tracking=tracking_kwargs(self.cfg), n_candidates=1,
                             diffusion_horizon=self.cfg.horizon,
                             diffusion_steps=self.cfg.sample_steps or self.cfg.n_diffusion, stride=self.cfg.stride,
                             target=self.manifest.get("target"))

    def encode_demo(self, demo) -> DemoContext:
        return mask_free(self.spec, demo)

    @torch.no_grad()
    def plan_batch(self, states, contexts, seeds=None, n_candidates: Optional[int] = None, goals=None,
                   candidates: bool = False) -> List[dict]:
        t0 = time.perf_counter()
        no_goals(goals, self.method)
        s = torch.as_tensor(np.asarray(states, dtype=np.float32)).reshape(-1, self.spec.state_dim)
        check_contexts(contexts, len(s), 1)
        a_dim = self.spec.action_dim
        seeds = seed_list(seeds, len(s))
        out = []
        for i in range(len(s)):
            g = torch.Generator().manual_seed(int(seeds[i])) if seeds[i] is not None else self._rng
            start_n = self.lim(torch.cat([torch.zeros(a_dim), s[i]]))[a_dim:]
            cond = {0: start_n[None], self.cfg.knots - 1: self.goal_n[None]}
            x = self.model.sample((1, self.cfg.knots, a_dim + self.spec.state_dim), cond, generator=g,
                                  n_steps=self.cfg.sample_steps or None)
            x = self.lim.inverse(x[0]).numpy()
            steps = np.arange(self.cfg.horizon)
            full = np.stack([np.interp(steps, self.knot_t, x[:, c]) for c in range(x.shape[1])], 1)
            if self.plan_len > self.cfg.horizon:       # hold the last planned state (zero velocity, no action)
                hold = full[-1:].copy()
                hold[:, :a_dim] = 0.0
                hold[:, [a_dim + int(i) for i in self.cfg.velocity_dims]] = 0.0
                full = np.concatenate([full, np.repeat(hold, self.plan_len - self.cfg.horizon, 0)])
            obs = full[:, a_dim:].astype(np.float32)
            obs[0] = s[i].numpy()
            out.append({"observations": obs, "actions": np.clip(full[:, :a_dim], -1, 1).astype(np.float32),
                        "token": 0, "q": 0.0, "n_feasible": 1, "fallback": None,
                        "diagnostics": {"rounds": 1, "n_sampled": 0, "batch_size": len(s)}})
        dt = (time.perf_counter() - t0) * 1000
        for o in out:
            o["diagnostics"]["plan_ms"] = dt
        return out


def load(path, method: str, overrides: Optional[dict] = None) -> DiffuserPlanner:
    cfg_all, t, manifest = art.read_method_artifacts(path, method, ["diffuser"])
    spec = WorldSpec.from_dict(cfg_all["spec"])
    cfg = plan_overrides(DiffuserConfig.from_dict(cfg_all["diffuser"]), overrides, fields=PLAN_FIELDS,
                         section="diffuser")
    model = build(cfg, spec)
    art.load_weights(model.net, t["diffuser"], "model", path)
    return DiffuserPlanner(spec, cfg, model, Limits.from_state(t["diffuser"], "norm.traj"), method,
                           art.manifest_hash(Path(path)), manifest, Path(path))
