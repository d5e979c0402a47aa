"""Mask-conditioned critic Q(s, o, m) (paper Eq. 4, Algorithm 1), or the goal-conditioned
Q(s, o, m, g) (``CriticConfig.goal_conditioned``): two Q heads for clipped double Q.

Inputs: ``state`` (B, state_dim) and ``option`` features (B, F) normalized; ``mask`` (B, L) in {0, 1}.
The option enters through a fixed summary (``option_features``): its skill-space positions at a few
steps and its end state, so the critic sees where the option goes without its full action sequence.
With a goal, the state input is ``goal_state_input`` (the state and the normalized goal) and the
option features gain the goal's offset from the option's end (``goal_option_features``): the same
network, wider first layer. ``goal_rewards`` is the task's reward against any goal, the one rule
training (relabelled goals) and planning (the request's goal) share.
"""
from __future__ import annotations

import functools
from typing import Optional, Tuple

import torch
import torch.nn as nn

from planner_server.components.nn import linear_stack, mlp, run_linear_stack, weights_key


@functools.lru_cache(maxsize=None)
def _feature_steps(h: int, n_points: int) -> torch.Tensor:
    """The ``n_points`` steps of an H-step option that ``option_features`` reads (the last is H - 1)."""
    with torch.inference_mode(False), torch.no_grad():
        return torch.linspace(h / n_points - 1, h - 1, n_points).round().long()


def option_features(obs: torch.Tensor, skill_slice, n_points: int = 8) -> torch.Tensor:
    """(B, H, state_dim) normalized option observations -> (B, n_points * skill_dim + state_dim)."""
    idx = _feature_steps(obs.shape[1], n_points)
    pos = obs[:, idx, skill_slice[0]:skill_slice[1]].flatten(1)
    return torch.cat([pos, obs[:, -1]], -1)


def goal_rewards(obs: torch.Tensor, goal: torch.Tensor, spec) -> torch.Tensor:
    """The task's per-step reward of raw states ``obs`` (..., state_dim) for raw ``goal`` (..., goal_dim,
    broadcast against them): ``spec.reward_values`` at the goal (within ``goal_radius`` of
    ``state[goal_dims]``) or elsewhere."""
    a, b = spec.goal_dims
    at_goal, elsewhere = spec.reward_values
    d = torch.linalg.vector_norm(obs[..., a:b] - goal, dim=-1)
    return torch.where(d <= spec.goal_radius, at_goal, elsewhere).to(obs.dtype)


def normalize_goal(goal: torch.Tensor, obs_norm, spec) -> torch.Tensor:
    """Raw goals (B, goal_dim) in the normalized units of the state entries they name."""
    a, b = spec.goal_dims
    return (goal - obs_norm.mean[a:b]) / obs_norm.std[a:b]


def goal_state_input(state_n: torch.Tensor, goal_n: torch.Tensor) -> torch.Tensor:
    """The critic's per-row input with a goal: the normalized state, then the normalized goal."""
    return torch.cat([state_n, goal_n], -1)


def goal_option_features(feat: torch.Tensor, goal_n: torch.Tensor, spec) -> torch.Tensor:
    """``option_features`` (N, F) plus the goal's offset from the option's last state (N, goal_dim),
    in normalized units (the last ``state_dim`` entries of ``feat`` are that state)."""
    a, b = spec.goal_dims
    end = feat[..., feat.shape[-1] - spec.state_dim:]
    return torch.cat([feat, goal_n - end[..., a:b]], -1)


def in_option_return(rewards: torch.Tensor, gamma: float) -> torch.Tensor:
    """(B, H-1) rewards of an option's own states after the first -> (B,) their discounted sum,
    scaled by (1 - gamma) like the critic's values. With ``CriticConfig.known_reward`` this part of
    Q is computed from the option's states, and the heads learn only the rest (the reward at the
    end state and the masked value beyond it)."""
    disc = _discounts(rewards.shape[1], float(gamma), rewards.dtype, rewards.device)
    return (rewards * disc).sum(-1) * (1 - gamma)


@functools.lru_cache(maxsize=64)
def _discounts(n: int, gamma: float, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """gamma ** [0, 1, ..., n - 1] (``in_option_return``'s weights), made once per length and device."""
    with torch.inference_mode(False), torch.no_grad():
        return gamma ** torch.arange(n, dtype=dtype, device=device)


def known_reward_terms(rewards: torch.Tensor, gamma: float,
                       reward_max: Optional[float]) -> Tuple[torch.Tensor, torch.Tensor, float]:
    """The ``known_reward`` rule, the one place training and planning take it from.

    ``rewards`` (B, H): the reward of each of an option's own states. Returns the in-option return
    of the states after the first, whether the option's last state is absorbing (it earns
    ``reward_max``, the best reward of the data; ``None`` = nothing absorbs), and the value of
    staying there (gamma^(H-1) * r_max, scaled)."""
    h = rewards.shape[1]
    known = in_option_return(rewards[:, 1:], gamma)
    if reward_max is None:
        return known, torch.zeros(len(rewards), dtype=torch.bool), 0.0
    return known, rewards[:, -1] >= reward_max, float(gamma ** (h - 1) * reward_max)


def compose_q(heads: torch.Tensor, known: torch.Tensor, absorbed: torch.Tensor, tail: float) -> torch.Tensor:
    """Q with ``known_reward``: the in-option return plus, after the option's last own state, either
    the heads' value or, where that state earns the best reward and is absorbing, ``tail`` (the
    value of staying there: gamma^(H-1) * r_max, scaled)."""
    return known + torch.where(absorbed, torch.full_like(heads, tail), heads)


class QHead(nn.Module):
    def __init__(self, state_dim: int, option_dim: int, codebook_size: int, hidden: int, n_layers: int,
                 mask_emb: int):
        super().__init__()
        self.mask_net = nn.Linear(codebook_size, mask_emb)
        self.net = mlp(state_dim + option_dim + mask_emb, hidden, 1, n_layers)

    def embed(self, mask: torch.Tensor) -> torch.Tensor:
        """(B, L) mask -> (B, mask_emb); computed once per mask and shared by all its candidates."""
        return torch.tanh(self.mask_net(mask) / mask.sum(-1, keepdim=True).clamp_min(1.0).sqrt())

    def forward(self, state, option, mask=None, emb=None):
        if emb is None:
            emb = self.embed(mask)
        return self.net(torch.cat([state, option, emb], -1)).squeeze(-1)

    def grouped(self, state: torch.Tensor, option: torch.Tensor, emb: torch.Tensor,
                group: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Q of options that share states: ``state`` (B, S) and ``emb`` (B, E) once per state,
        ``option`` (N, O) and ``group`` (N,) the state of each option (default: N = B * n options
        in B consecutive groups of n) -> (N,). The same function as ``forward`` on the repeated rows
        (equal up to float rounding): the first layer's state and mask columns are applied once per
        state, not once per option. With one state, ``group`` is not needed (every option is its)."""
        w_s, w_o, w_e, bias, tail = self._grouped_weights(state.shape[-1], option.shape[-1])
        shared = torch.addmm(bias, state, w_s) + emb @ w_e                          # (B, hidden)
        if len(state) == 1:             # one state: the same rows as shared[group], without the gather
            h = torch.addmm(shared, option, w_o)
        else:
            if group is None:
                group = torch.arange(len(state), device=state.device).repeat_interleave(len(option) // len(state))
            h = torch.addmm(shared[group], option, w_o)
        return run_linear_stack(tail, h).squeeze(-1)      # the Sequential after the first layer

    def _grouped_weights(self, s_dim: int, o_dim: int) -> tuple:
        """The first layer's weight split into its state, option and mask columns (transposed views
        of the same storage) and its bias, and the later layers as ``nn.linear_stack``, kept until
        the parameters change: the calls ``grouped`` makes per decision, less their overhead."""
        first = self.net[0]
        # views taken under no_grad carry no gradient and those under inference mode are special:
        # kept per mode, so a call that trains through them gets views that do
        key = (s_dim, o_dim, torch.is_grad_enabled(), torch.is_inference_mode_enabled(), weights_key(self.net))
        cache = self.__dict__.get("_grouped_cache")
        if cache is None or cache[0] != key:
            w_s, w_o, w_e = first.weight.split([s_dim, o_dim, first.weight.shape[1] - s_dim - o_dim], 1)
            tail = linear_stack(list(self.net)[1:])
            if tail is None:
                raise TypeError("QHead.grouped runs an mlp (Linear layers with SiLU or ReLU between them)")
            cache = (key, (w_s.t(), w_o.t(), w_e.t(), first.bias, tail))
            self.__dict__["_grouped_cache"] = cache
        return cache[1]


class MaskedCritic(nn.Module):
    def __init__(self, state_dim: int, option_dim: int, codebook_size: int, hidden: int = 256,
                 n_layers: int = 3, mask_emb: int = 128):
        super().__init__()
        self.q1 = QHead(state_dim, option_dim, codebook_size, hidden, n_layers, mask_emb)
        self.q2 = QHead(state_dim, option_dim, codebook_size, hidden, n_layers, mask_emb)

    def forward(self, state, option, mask):
        return self.q1(state, option, mask), self.q2(state, option, mask)

    def q_min(self, state, option, mask=None, emb=None):
        """min(Q1, Q2); ``emb`` is a pair of precomputed mask embeddings (one per head)."""
        e1, e2 = emb if emb is not None else (self.q1.embed(mask), self.q2.embed(mask))
        return torch.minimum(self.q1(state, option, emb=e1), self.q2(state, option, emb=e2))

    def q_min_grouped(self, state, option, emb, group: Optional[torch.Tensor] = None):
        """min(Q1, Q2) of options that share states (see ``QHead.grouped``); ``emb`` one pair per state."""
        return torch.minimum(self.q1.grouped(state, option, emb[0], group),
                             self.q2.grouped(state, option, emb[1], group))


def build_critic(cfg, state_dim: int, option_dim: int, codebook_size: int, goal_dim: int = 0) -> MaskedCritic:
    """The critic a ``CriticConfig`` describes; ``goal_dim`` > 0 (goal-conditioned): its per-row
    input is ``goal_state_input`` (state_dim + goal_dim wide) and ``option_dim`` counts the goal
    offset of ``goal_option_features``."""
    return MaskedCritic(state_dim + goal_dim, option_dim, codebook_size, hidden=cfg.hidden,
                        n_layers=cfg.n_layers, mask_emb=cfg.mask_emb)
