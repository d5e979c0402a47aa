"""A state-feedback policy behind the planner contract (BC, BC_ta, DARA): each call returns one
action; no mask; and the ``PlannerInfo`` of a mask-free planner."""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Callable, List, Optional

import numpy as np
import torch

from planner_server.methods.base import BasePlanner, DemoContext, PlannerInfo, check_contexts, no_goals
from shared.specs import WorldSpec


def mask_free(spec: WorldSpec, demo, data=None) -> DemoContext:
    """``encode_demo`` of a planner that uses no mask: the demo's shape is checked, the mask is one
    true bit, ``data`` whatever the planner keeps of the demo."""
    demo = np.asarray(demo, dtype=np.float64)
    if demo.ndim != 2 or demo.shape[1] != spec.skill_dim:
        raise ValueError(f"demo must be (T, {spec.skill_dim}), got {tuple(demo.shape)}")
    return DemoContext(mask=np.ones(1, dtype=bool), n_windows=0, data=data)


def mask_free_info(spec: WorldSpec, method: str, manifest_hash: str, manifest: dict, execution: str = "open_loop",
                   replan_every: Optional[int] = None, option_obs_dim: Optional[int] = None, tracking=None,
                   needs_demo: Optional[bool] = None, **extra) -> PlannerInfo:
    """The ``PlannerInfo`` of a mask-free planner (codebook size 1)."""
    return PlannerInfo(spec=spec, method=method, manifest_hash=manifest_hash, codebook_size=1, needs_mask=False,
                       needs_demo=needs_demo, execution=execution, replan_every=replan_every,
                       option_obs_dim=option_obs_dim, tracking=tracking,
                       extra={"dataset_id": manifest.get("dataset_id"), "code_version": manifest.get("code_version"),
                              **extra})


class ReactivePlanner(BasePlanner):
    """``policy(states (B, S)) -> actions (B, A)`` in [-1, 1] behind the contract.

    ``spec`` is the world's spec with ``horizon = 1`` (a plan is one step), so the service's shape
    checks and the runner (which executes ``len(plan["actions"])`` steps) need nothing special.
    ``encode_demo`` checks the demo and returns an all-true mask of size 1; ``info().needs_mask`` is False.
    """

    def __init__(self, spec: WorldSpec, method: str, policy: Callable[[torch.Tensor], torch.Tensor],
                 manifest_hash: str = "", manifest: Optional[dict] = None, path: Optional[Path] = None,
                 info_extra: Optional[dict] = None):
        self.world_spec = spec
        self.spec = dataclasses.replace(spec, horizon=1)
        self.method, self.policy = method, policy
        self.manifest_hash, self.manifest, self.path = manifest_hash, manifest or {}, path
        self.info_extra = info_extra or {}

    def info(self) -> PlannerInfo:
        return mask_free_info(self.spec, self.method, self.manifest_hash, self.manifest, execution="open_loop",
                              replan_every=1, **self.info_extra)

    def encode_demo(self, demo) -> DemoContext:
        return mask_free(self.spec, demo)

    @torch.no_grad()
    def plan_batch(self, states, contexts, seeds=None, n_candidates: Optional[int] = None, goals=None,
                   candidates: bool = False) -> List[dict]:
        t0 = time.perf_counter()
        no_goals(goals, self.method)
        s = torch.as_tensor(np.asarray(states, dtype=np.float32)).reshape(-1, self.spec.state_dim)
        check_contexts(contexts, len(s), 1)
        a = self.policy(s).clamp(-1.0, 1.0).numpy().astype(np.float32)
        dt = (time.perf_counter() - t0) * 1000
        sn = s.numpy()
        return [{"observations": sn[i:i + 1].copy(), "actions": a[i:i + 1].copy(), "token": 0, "q": 0.0,
                 "n_feasible": 1, "fallback": None,
                 "diagnostics": {"rounds": 1, "n_sampled": 0, "batch_size": len(sn), "plan_ms": dt}}
                for i in range(len(sn))]
