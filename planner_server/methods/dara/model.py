"""DARA's pieces (pure computation): the transitions with their task rewards, the two domain
classifiers' networks and the reward correction ``delta_r`` they give."""
from __future__ import annotations

import numpy as np
import torch

from planner_server.components.nn import relu_mlp
from planner_server.components.normalize import Normalizer
from planner_server.methods.dara.config import DARAConfig
from shared.specs import WorldSpec


class Transitions:
    def __init__(self, data, spec: WorldSpec):
        v = np.flatnonzero(data.valid)
        a, b = spec.skill_slice
        self.s = torch.from_numpy(data.observations[v]).float()
        self.a = torch.from_numpy(data.actions[v]).float()
        self.s2 = torch.from_numpy(data.observations[v + 1]).float()
        self.r = torch.from_numpy(np.asarray(spec.reward(data.observations[v + 1, a:b]), dtype=np.float32))

    def __len__(self):
        return len(self.s)


def classifiers(spec: WorldSpec, cfg: DARAConfig):
    """``q(target | s, a, s')`` and ``q(target | s, a)`` as logit networks."""
    S, A = spec.state_dim, spec.action_dim
    return relu_mlp(2 * S + A, cfg.hidden, cfg.depth, 1), relu_mlp(S + A, cfg.hidden, cfg.depth, 1)


@torch.no_grad()
def delta_r(c_sas, c_sa, tr: Transitions, s_norm: Normalizer, clip: float) -> torch.Tensor:
    out = []
    for k in range(0, len(tr), 8192):
        s, a, s2 = s_norm(tr.s[k:k + 8192]), tr.a[k:k + 8192], s_norm(tr.s2[k:k + 8192])
        d = c_sas(torch.cat([s, a, s2], -1)).squeeze(-1) - c_sa(torch.cat([s, a], -1)).squeeze(-1)
        out.append(d.clamp(-clip, clip))
    return torch.cat(out)
