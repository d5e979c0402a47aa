"""Train the mask-conditioned critic with masked Bellman updates (Eq. 4, Algorithm 1).

Cheap path: instead of running the diffuser inside every critic step, each dataset end state
gets a precomputed *bank* of the K dataset options that start nearest to it (in normalized
state), with their tokens. A step then is: sample options and random masks, filter each bank by
its mask, pick the best feasible target option by target Q1, smooth it with clipped noise, take
min(Q1', Q2') there (clipped double Q), or the terminal reward r(s') where no option is feasible
(Eq. 2), and regress both critics on R(o) + gamma^H * V. Targets follow by Polyak averaging.
Rewards are scaled by (1 - gamma) so values lie in [0, 1].
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import torch
import torch.nn.functional as F

from planner_server.methods.mstt.config import CriticConfig
from planner_server.methods.mstt.models.critic import (MaskedCritic, build_critic, compose_q, known_reward_terms,
                                                       option_features)
from planner_server.components.normalize import Normalizer
from planner_server.methods.mstt.train.common import Checkpointer, StepLogger, Windows, progress


@dataclass
class CriticTables:
    """Per-window tables (index = position in ``win.starts``)."""

    s: torch.Tensor          # (M, state_dim) normalized start state
    feat: torch.Tensor       # (M, F) option features
    ret: torch.Tensor        # (M,) scaled discounted return over the option
    s_end: torch.Tensor      # (M, state_dim) normalized end state
    r_end: torch.Tensor      # (M,) scaled reward at the end state (Eq. 2's terminal value)
    tokens: torch.Tensor     # (M,)
    bank: torch.Tensor       # (M, K) positions of the target candidates at the end state
    absorb: Optional[torch.Tensor] = None   # (M,) bool: the end state is absorbing (value ``v_absorb``)
    v_absorb: float = 0.0
    known: Optional[torch.Tensor] = None    # (M,) the option's in-option return (``known_reward``)
    own_absorb: Optional[torch.Tensor] = None   # (M,) bool: the option's last own state is absorbing
    tail: float = 0.0                       # the value of staying there from then on (scaled)
    reward_max: Optional[float] = None      # the best reward of the data, where it is absorbing

    def to(self, device) -> "CriticTables":
        """A copy with every tensor on ``device``."""
        moved = {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in vars(self).items()}
        return CriticTables(**moved)

    def q(self, heads: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        """The heads' output for the options at ``pos`` -> Q (identity unless ``known_reward``)."""
        if self.known is None:
            return heads
        return compose_q(heads, self.known[pos], self.own_absorb[pos], self.tail)


def build_tables(win: Windows, tokens: torch.Tensor, obs_norm: Normalizer, bank_size: int,
                 gamma: float, vel_weight: float = 0.3, key_cap: int = 40_000, show_progress: bool = True,
                 dead_end: str = "terminal_reward", absorb_best_reward: bool = False,
                 known_reward: bool = False) -> CriticTables:
    h, spec = win.horizon, win.spec
    starts = win.starts
    # windows whose end state is itself a window start keep a bank entry for their own continuation
    with torch.no_grad():
        feats = []
        for i in range(0, len(starts), 8192):
            feats.append(option_features(obs_norm(win.obs_windows(starts[i:i + 8192])), spec.skill_slice))
        feat = torch.cat(feats)
        rew = torch.from_numpy(spec.reward(win.obs[:, spec.skill_slice[0]:spec.skill_slice[1]].numpy())).float()
        disc = gamma ** torch.arange(h).float()
        ret = (rew[starts[:, None] + 1 + torch.arange(h)] * disc).sum(1) * (1 - gamma)
        absorbing = absorb_best_reward and float(rew.max()) > float(rew.min())
        known = own_absorb = None
        tail = 0.0
        if known_reward:       # the same rule as the planner's (models.critic.known_reward_terms)
            known, own_absorb, tail = known_reward_terms(rew[starts[:, None] + torch.arange(h)], gamma,
                                                         float(rew.max()) if absorbing else None)
        end = starts + h
        s_end = obs_norm(win.obs[end])
        if dead_end == "min_return":            # r_min / (1 - gamma), scaled by (1 - gamma)
            r_end = torch.full((len(end),), float(rew.min()))
        else:                                    # Eq. 2: the terminal reward r(s')
            r_end = rew[end] * (1 - gamma)
        # nearest dataset options to every end state
        w = torch.ones(spec.state_dim)
        a, b = spec.skill_slice
        w[:] = vel_weight
        w[a:b] = 1.0
        stride = max(1, len(starts) // key_cap)
        key_pos = torch.arange(0, len(starts), stride)
        keys = obs_norm(win.obs[starts[key_pos]]) * w
        queries = s_end * w
        bank = torch.empty(len(starts), bank_size, dtype=torch.long)
        bar = progress(len(starts), "critic bank", show_progress)
        for i in range(0, len(starts), 1024):
            d = torch.cdist(queries[i:i + 1024], keys)
            bank[i:i + 1024] = key_pos[d.topk(bank_size, largest=False).indices]
            bar.update(min(1024, len(starts) - i))
        bar.close()
        # the true continuation is always a candidate when it exists
        pos_of = torch.full((len(win.obs) + 1,), -1, dtype=torch.long)
        pos_of[starts] = torch.arange(len(starts))
        cont = pos_of[end.clamp(max=len(win.obs))]
        has = cont >= 0
        bank[has, 0] = cont[has]
        absorb, v_absorb = None, 0.0
        if absorbing:           # r_max / (1 - gamma), scaled by (1 - gamma)
            absorb, v_absorb = rew[end] >= rew.max(), float(rew.max())
    return CriticTables(obs_norm(win.obs[starts]), feat, ret, s_end, r_end, tokens, bank, absorb, v_absorb,
                        known, own_absorb, tail, v_absorb if absorb is not None else None)


class MaskSampler:
    """Random skill masks for training (Algorithm 1, line 4), in three flavours.

    - ``stretch``: the tokens of a random stretch of dataset driving (the shape of a demo's mask),
      containing the sample's own option with probability ``own``, plus a few random tokens;
    - ``bernoulli``: independent Bernoulli(0.5) bits (the paper's literal choice);
    - ``mixed``: half and half.
    """

    def __init__(self, tokens: torch.Tensor, codebook_size: int, cfg: CriticConfig, horizon: int,
                 arrival: Optional[torch.Tensor] = None, arrival_stay: Optional[torch.Tensor] = None):
        self.tokens, self.L, self.cfg, self.h = tokens, codebook_size, cfg, horizon
        self.next_arr = None
        if arrival is not None and cfg.route_masks > 0 and bool(arrival.any()):
            # for every window position, the next position whose window ends in the best-reward
            # region (M = none), and the stay codes at that arrival point (one row per arrival)
            m_total = len(tokens)
            idx = torch.where(arrival, torch.arange(m_total), torch.full((m_total,), m_total))
            self.next_arr = torch.flip(torch.cummin(torch.flip(idx, [0]), 0).values, [0])
            self.row_of = torch.full((m_total + 1,), -1, dtype=torch.long)
            self.row_of[torch.nonzero(arrival).flatten()] = torch.arange(int(arrival.sum()))
            self.arrival_stay = arrival_stay

    def __call__(self, pos: torch.Tensor) -> torch.Tensor:
        b = len(pos)
        kind = self.cfg.mask_kind
        if kind == "bernoulli":
            m = (torch.rand(b, self.L) < 0.5).float()
        else:
            m = self._stretch(pos)
            if kind == "mixed":
                bern = (torch.rand(b, self.L) < 0.5).float()
                pick = (torch.rand(b, 1) < 0.5).float()
                m = pick * bern + (1 - pick) * m
        if self.next_arr is not None:
            m = self._route(pos, m)
        return m

    def _route(self, pos: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        """Route masks, the shape of a demo's: the tokens of the data's own path from (a little before)
        the sample's option to the next time the data reaches the best reward, plus the stay codes at
        that point when given, plus a few random tokens; for ``route_masks`` of the samples whose path
        arrives within ``route_max`` steps (the others keep their mask)."""
        c, b, m_total = self.cfg, len(pos), len(self.tokens)
        nxt = self.next_arr[pos]
        ok = (nxt < m_total) & (nxt - pos <= c.route_max) & (torch.rand(b) < c.route_masks)
        if not ok.any():
            return m
        rows = torch.nonzero(ok).flatten()
        p, e = pos[rows], nxt[rows]
        back = (torch.rand(len(rows)) * c.stretch_min).long()
        lo = (p - back).clamp(min=0)
        n = e - lo + 1
        span = int(n.max())
        idx = lo[:, None] + torch.arange(span)[None]
        valid = torch.arange(span)[None] < n[:, None]
        tok = self.tokens[idx.clamp(max=m_total - 1)]
        r = torch.zeros(len(rows), self.L)
        r.scatter_(1, torch.where(valid, tok, tok[:, :1]), 1.0)
        if self.arrival_stay is not None:
            r = torch.maximum(r, self.arrival_stay[self.row_of[e]].float())
        r = torch.maximum(r, (torch.rand(len(rows), self.L) < c.mask_extra).float())
        m = m.clone()
        m[rows] = r
        return m

    def _stretch(self, pos: torch.Tensor) -> torch.Tensor:
        c, b, m_total = self.cfg, len(pos), len(self.tokens)
        n_win = torch.randint(c.stretch_min, c.stretch_max + 1, (b,)) - self.h + 1
        n_win = n_win.clamp(min=1)
        own = torch.rand(b) < c.own_stretch
        lo_own = pos - (torch.rand(b) * n_win.float()).long()
        lo_rand = (torch.rand(b) * (m_total - n_win).float()).long()
        lo = torch.where(own, lo_own, lo_rand).clamp(0, m_total - 1)
        span = int(n_win.max())
        idx = lo[:, None] + torch.arange(span)[None]
        valid = (torch.arange(span)[None] < n_win[:, None]) & (idx < m_total)
        tok = self.tokens[idx.clamp(max=m_total - 1)]
        m = torch.zeros(b, self.L)
        m.scatter_(1, torch.where(valid, tok, tok[:, :1]), 1.0)
        m = torch.maximum(m, (torch.rand(b, self.L) < c.mask_extra).float())
        return m


def td_targets(target: MaskedCritic, tab: CriticTables, pos: torch.Tensor, mask: torch.Tensor,
               gamma_h: float, noise: float, noise_clip: float):
    """Masked Bellman targets y = R(o) + gamma^H * V^m(s') for the options at ``pos`` (Eq. 4 + Eq. 2)."""
    b = len(pos)
    bk = tab.bank[pos]                                      # (B, K)
    k = bk.shape[1]
    feas = mask.gather(1, tab.tokens[bk]) > 0.5             # (B, K)
    s2 = tab.s_end[pos]
    e1, e2 = target.q1.embed(mask), target.q2.embed(mask)
    s2k = s2[:, None].expand(b, k, -1).reshape(b * k, -1)
    o2k = tab.feat[bk].reshape(b * k, -1)
    q1 = target.q1(s2k, o2k, emb=e1[:, None].expand(b, k, -1).reshape(b * k, -1)).view(b, k)
    q1 = tab.q(q1, bk).masked_fill(~feas, float("-inf"))
    best = bk[torch.arange(b, device=bk.device), q1.argmax(1)]
    o_best = tab.feat[best]
    if noise > 0:
        o_best = o_best + (torch.randn_like(o_best) * noise).clamp(-noise_clip, noise_clip)
    v = tab.q(torch.minimum(target.q1(s2, o_best, emb=e1), target.q2(s2, o_best, emb=e2)), best)
    any_feas = feas.any(1)
    v = torch.where(any_feas, v, tab.r_end[pos])
    if tab.absorb is not None:
        v = torch.where(tab.absorb[pos], torch.full_like(v, tab.v_absorb), v)
    return tab.ret[pos] + gamma_h * v, any_feas


def train_critic(win: Windows, tokens: torch.Tensor, codebook_size: int, obs_norm: Normalizer, cfg: CriticConfig,
                 gamma: float, seed: int = 0, log_dir: Optional[Path] = None, resume: bool = False,
                 show_progress: bool = True, stay_fn: Optional[Callable[[torch.Tensor], torch.Tensor]] = None,
                 device: str = "cpu"):
    """``stay_fn`` (B, skill_dim) raw points -> (B, L) bool stay codes, for route masks
    (``cfg.route_masks``): they then admit staying where the route arrives, as a demo's mask does.

    The tables are built on the CPU and moved to ``device`` with the critics; sample positions and
    masks are drawn on the CPU (the same draws on every device). The critic comes back on the CPU."""
    torch.manual_seed(seed)
    dev = torch.device(device)
    tab = build_tables(win, tokens, obs_norm, cfg.bank_size, gamma, show_progress=show_progress,
                       dead_end=cfg.dead_end, absorb_best_reward=cfg.absorb_best_reward,
                       known_reward=cfg.known_reward).to(dev)
    m_total = len(win.starts)
    n_hold = int(m_total * cfg.holdout)
    train_pos = torch.arange(0, m_total - n_hold)
    hold_pos = torch.arange(m_total - n_hold, m_total)
    critic = build_critic(cfg, win.obs.shape[1], tab.feat.shape[1], codebook_size).to(dev)
    target = copy.deepcopy(critic).requires_grad_(False)
    opt = torch.optim.Adam(critic.parameters(), lr=cfg.lr)
    ckpt = Checkpointer(log_dir, "critic", every=max(1, cfg.steps // 5))
    start = ckpt.load({"critic": critic, "target": target}, opt) if resume else 0
    arrival = arrival_stay = None
    if cfg.route_masks > 0:
        a, b = win.spec.skill_slice
        end_pos = win.obs[win.starts + win.horizon, a:b]
        rew = torch.from_numpy(win.spec.reward(end_pos.numpy())).float()
        arrival = rew >= rew.max()
        if float(rew.max()) <= float(rew.min()):
            arrival = torch.zeros_like(arrival)
        if stay_fn is not None and bool(arrival.any()):
            pts = end_pos[arrival]
            arrival_stay = torch.cat([stay_fn(pts[i:i + 2048]) for i in range(0, len(pts), 2048)])
    sampler = MaskSampler(tokens, codebook_size, cfg, win.horizon, arrival, arrival_stay)
    gamma_h = gamma ** win.horizon
    log = StepLogger(log_dir / "critic_log.csv" if log_dir else None, ["loss", "q_mean", "target_mean",
                                                                        "no_feasible_frac", "holdout_loss"])
    bar = progress(cfg.steps, "critic", show_progress, start)
    hold_loss, loss = None, None
    for step in range(start + 1, cfg.steps + 1):
        pos = train_pos[torch.randint(0, len(train_pos), (cfg.batch,))]
        mask = sampler(pos).to(dev)
        pos = pos.to(dev)
        with torch.no_grad():
            y, any_feas = td_targets(target, tab, pos, mask, gamma_h, cfg.target_noise, cfg.target_noise_clip)
        q1, q2 = critic(tab.s[pos], tab.feat[pos], mask)
        q1, q2 = tab.q(q1, pos), tab.q(q2, pos)
        loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        with torch.no_grad():
            for p, tp in zip(critic.parameters(), target.parameters()):
                tp.lerp_(p, cfg.tau)
        if step % 200 == 0 or step == cfg.steps:
            hold_loss = holdout_loss(critic, target, tab, hold_pos, sampler, gamma_h)
        if step % 10 == 0 or step == cfg.steps:
            log.log(step, loss=loss.item(), q_mean=q1.mean().item(), target_mean=y.mean().item(),
                    no_feasible_frac=1 - any_feas.float().mean().item(),
                    holdout_loss=hold_loss if step % 200 == 0 or step == cfg.steps else None)
        ckpt.maybe_save(step, {"critic": critic, "target": target}, opt)
        bar.update(1)
        if step % 100 == 0:
            bar.set_postfix(loss=f"{loss.item():.5f}", q=f"{q1.mean().item():.3f}")
    bar.close()
    log.close()
    stats = {"holdout_masked_bellman_loss": holdout_loss(critic, target, tab, hold_pos, sampler, gamma_h),
             "final_train_loss": None if loss is None else float(loss.item()), "n_windows": m_total, "n_holdout": n_hold,
             "reward_max": tab.reward_max}
    return critic.cpu().eval(), stats


@torch.no_grad()
def holdout_loss(critic, target, tab, hold_pos, sampler, gamma_h, n: int = 2048) -> Optional[float]:
    if len(hold_pos) == 0:
        return None
    g = torch.Generator().manual_seed(1234)
    pos = hold_pos[torch.randint(0, len(hold_pos), (min(n, len(hold_pos)),), generator=g)]
    state = torch.get_rng_state()
    torch.manual_seed(4321)
    mask = sampler(pos).to(tab.s.device)
    pos = pos.to(tab.s.device)
    y, _ = td_targets(target, tab, pos, mask, gamma_h, 0.0, 0.0)
    torch.set_rng_state(state)
    q1, q2 = critic(tab.s[pos], tab.feat[pos], mask)
    q1, q2 = tab.q(q1, pos), tab.q(q2, pos)
    return float(0.5 * (F.mse_loss(q1, y) + F.mse_loss(q2, y)))
