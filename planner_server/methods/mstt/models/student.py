"""The few-step student of the option diffuser (``plan.sampler=distilled``).

The student is an :class:`OptionDiffuser` on the teacher's schedule (same trajectory layout,
normalization and time embedding), possibly narrower. It samples by the same deterministic DDIM
update as the teacher's ``ddim`` sampler, over ``distill.student_steps`` (1 to 4) of the trained
timesteps, from the same single draw x_T; training (``train/distill.py``) makes that short chain
land where the teacher's long DDIM chain lands from the same x_T and start state. So a seed keeps
(nearly) its teacher candidates while a candidate costs 1 to 4 network passes instead of 6 to 16.
"""
from __future__ import annotations

from typing import List

import torch
import torch.nn as nn

from planner_server.methods.mstt.models.diffuser import OptionDiffuser, _chain_impl


def build_student(cfg, horizon: int, state_dim: int, action_dim: int) -> OptionDiffuser:
    """The student an ``MSTTConfig`` describes (``distill.hidden`` / ``n_layers``, 0 = the teacher's)."""
    return OptionDiffuser(horizon, state_dim, action_dim, hidden=cfg.distill.hidden or cfg.diffuser.hidden,
                          n_layers=cfg.distill.n_layers or cfg.diffuser.n_layers, n_steps=cfg.diffuser.n_steps,
                          predict="x0")


def same_shape(student: nn.Module, teacher: nn.Module) -> bool:
    """Whether the student can start from the teacher's weights (same parameter shapes)."""
    a, b = student.state_dict(), teacher.state_dict()
    return a.keys() == b.keys() and all(a[k].shape == b[k].shape for k in a)


def ddim_chain(model: OptionDiffuser, x_t: torch.Tensor, cond: torch.Tensor, steps: int) -> torch.Tensor:
    """``model``'s ``steps``-step DDIM chain from ``x_t`` (B, x_dim) at start states ``cond`` (B, obs_dim,
    normalized), differentiable in the model's weights: the very function ``OptionDiffuser.sample``
    runs (``_chain_impl``), on the float32 weights, with schedule constants that are no
    inference tensors (so autograd may save them)."""
    tembs, coefs = model._schedule(cond.device, steps, "ddim")
    tembs: List[torch.Tensor] = [t.clone() for t in tembs]
    coefs = [[v.clone() for v in c] for c in coefs]
    lin = [m for m in model.net if isinstance(m, nn.Linear)]
    return _chain_impl(x_t, cond, x_t[None], tembs, coefs, [m.weight for m in lin], [m.bias for m in lin],
                       False, False, model.predict == "x0")
