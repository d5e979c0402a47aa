"""Loading MSTT's components from their tensors: the one sequence training and the planner share.

A component's tensors (one safetensors file each) hold its weights under ``model.`` and its
normalization statistics beside them (``norm.skill``; ``norm.obs`` and ``norm.traj``), so a
component is always loaded together with the statistics it was trained on.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Optional

import torch

from planner_server.artifacts import ArtifactError, sub
from planner_server.methods.mstt.config import MSTTConfig
from planner_server.methods.mstt.models.critic import MaskedCritic, build_critic
from planner_server.methods.mstt.models.diffuser import OptionDiffuser, build_diffuser
from planner_server.components.tokenizer import SkillTokenizer, build_tokenizer
from planner_server.components.normalize import Normalizer, TrajCodec
from shared.specs import WorldSpec


@dataclass
class Components:
    tokenizer: Optional[SkillTokenizer] = None
    tok_norm: Optional[Normalizer] = None
    diffuser: Optional[OptionDiffuser] = None
    obs_norm: Optional[Normalizer] = None
    codec: Optional[TrajCodec] = None
    critic: Optional[MaskedCritic] = None
    student: Optional[OptionDiffuser] = None        # the few-step student (plan.sampler=distilled), if trained


def load_components(cfg: MSTTConfig, spec: WorldSpec, tensors: Mapping[str, Mapping[str, torch.Tensor]],
                    critic_option_dim: Optional[int] = None, where: str = "") -> Components:
    """Build every component present in ``tensors`` ("tokenizer", "diffuser", "critic", "student") from its
    config, load its weights (eval mode) and its normalization statistics."""
    out = Components()
    try:
        if "tokenizer" in tensors:
            tt = tensors["tokenizer"]
            out.tokenizer = build_tokenizer(cfg.tokenizer, cfg.horizon, spec.skill_dim)
            out.tokenizer.load_state_dict(sub(tt, "model"))
            out.tokenizer.eval()
            out.tok_norm = Normalizer.from_state(tt, "norm.skill")
        if "diffuser" in tensors:
            dt = tensors["diffuser"]
            out.diffuser = build_diffuser(cfg.diffuser, cfg.horizon, spec.state_dim, spec.action_dim)
            out.diffuser.load_state_dict(sub(dt, "model"))
            out.diffuser.eval()
            out.obs_norm = Normalizer.from_state(dt, "norm.obs")
            out.codec = TrajCodec.from_state(dt, "norm.traj", cfg.horizon, spec.state_dim, spec.action_dim)
        if "critic" in tensors:
            if critic_option_dim is None or out.tokenizer is None:
                raise KeyError("the critic needs the tokenizer and critic_option_dim")
            goal_dim = spec.goal_dim if cfg.critic.goal_conditioned else 0
            out.critic = build_critic(cfg.critic, spec.state_dim, int(critic_option_dim), out.tokenizer.codebook_size,
                                      goal_dim)
            out.critic.load_state_dict(sub(tensors["critic"], "model"))
            out.critic.eval()
        if "student" in tensors:
            from planner_server.methods.mstt.models.student import build_student

            out.student = build_student(cfg, cfg.horizon, spec.state_dim, spec.action_dim)
            out.student.load_state_dict(sub(tensors["student"], "model"))
            out.student.eval()
    except (RuntimeError, KeyError) as e:
        raise ArtifactError(f"{where or 'tensors'}: weights do not match the config ({str(e).splitlines()[0]})") from None
    return out
