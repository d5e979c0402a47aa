"""The planner: the one object the Zenoh service and the in-process runner both call.

It owns configuration, normalization and dict I/O around three I/O-free modules:
mask inference (section 4.3) and batched option selection (Algorithm 2).

Shapes: ``state`` (state_dim,), ``demo`` (T, skill_dim), ``mask`` (L,) bool; a plan is a dict with
``observations`` (H, state_dim), ``actions`` (H, action_dim), ``token``, ``q``, ``n_feasible``,
``fallback`` (None, or why no feasible candidate was found) and ``diagnostics``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence

import numpy as np
import torch

from planner_server import artifacts as art
from planner_server.methods.base import BasePlanner, DemoContext, PlannerInfo, check_contexts, no_goals, seed_list
from planner_server.methods.mstt.config import MSTTConfig
from planner_server.methods.mstt.models.critic import (compose_q, goal_option_features, goal_rewards, goal_state_input,
                                                       known_reward_terms, normalize_goal, option_features)
from planner_server.components.tokenizer import code_distance, stay_codes
from planner_server.methods.mstt.progress import (demo_guide, guide_geometry, guide_to_goal, progress_bonus,
                                                  resample_polyline)
from planner_server.components.nn import weights_key
from planner_server.components.normalize import Normalizer, TrajCodec
from shared.specs import WorldSpec


def _kept(cache: dict, key, make, limit: int = 1024):
    """``cache[key]``, made by ``make()`` where it is missing; a cache holding ``limit`` entries is
    emptied first (the planner's per-demo and per-goal caches, bounded)."""
    if key not in cache:
        if len(cache) >= limit:
            cache.clear()
        cache[key] = make()
    return cache[key]


@dataclass(frozen=True)
class DemoData:
    """What MSTT keeps of a demo beside its mask (``DemoContext.data``): the demo polyline for the
    progress term (None when it is off), and the demo's last point, the goal of a request that names
    none (None when the goal coordinates are not the demo's)."""

    guide: Optional[np.ndarray] = None
    end: Optional[np.ndarray] = None


class Planner(BasePlanner):
    def __init__(self, spec: WorldSpec, config: MSTTConfig, tokenizer, tok_norm: Normalizer, diffuser,
                 obs_norm: Normalizer, codec: TrajCodec, critic, data_speed: float,
                 manifest_hash: str = "", path: Optional[Path] = None, manifest: Optional[dict] = None,
                 code_error: Optional[dict] = None, reward_max: Optional[float] = None, device: str = "cpu",
                 student=None):
        self.spec, self.config = spec, config
        self.device = torch.device(device)
        self.tokenizer, self.tok_norm = tokenizer.eval().to(self.device), tok_norm.to(self.device)
        self.diffuser, self.obs_norm = diffuser.eval().to(self.device), obs_norm.to(self.device)
        self.codec = codec.to(self.device)
        self.critic = critic.eval().to(self.device)
        self.data_speed = float(data_speed)
        self.codebook_size = int(tokenizer.codebook_size)
        self.manifest_hash, self.path, self.manifest = manifest_hash, path, manifest or {}
        self._rng = torch.Generator().manual_seed(config.seed)
        with torch.no_grad():
            self._code_traj = tokenizer.code_trajectories()          # (L, H, skill_dim) normalized
        self.code_error = code_error
        self.reward_max = reward_max          # the best reward in the training data (absorbing, with known_reward)
        self.max_code_error = self._code_error_threshold(config.plan.code_error_quantile)
        from planner_server.devices import DeviceError, resolve_dtype

        try:        # None (float32), bfloat16, or qint8 (dynamic int8 linears: OptionDiffuser.sample)
            self._net_dtype = resolve_dtype(config.plan.sample_dtype, str(self.device))
        except DeviceError as e:
            raise art.ArtifactError(f"plan.sample_dtype={config.plan.sample_dtype}: {e}") from None
        self.sample_steps = int(config.plan.sample_steps or diffuser.n_steps)
        self.takes_goal = bool(config.critic.goal_conditioned)
        self._goal_is_skill = tuple(spec.goal_dims) == tuple(spec.skill_slice)     # goals are demo points
        self._demo_cut = {}                   # (demo guide, goal) -> its mask and guide up to the goal, bounded
        self._goal_stay = {}                  # a goal's stay tokens (bytes of the goal -> (L,) bool), bounded
        self._geo_cache = {}                  # a demo polyline's progress.guide_geometry, bounded
        self._emb_cache = {}                  # the critic's mask embeddings of a set of masks, bounded
        # what samples the candidates: the diffuser by its own sampler, or (plan.sampler=distilled) the
        # few-step student by the DDIM update over its distill.student_steps steps
        self.student = None if student is None else student.eval().to(self.device)
        self.sampling_model, self.chain_sampler = self.diffuser, config.plan.sampler
        if config.plan.sampler == "distilled":
            if self.student is None:
                raise art.ArtifactError("plan.sampler=distilled needs the diffuser's few-step student, which this "
                                        "artifact folder lacks: train it with 'mstt-train --only distill' "
                                        "(then --assemble)")
            self.sampling_model, self.chain_sampler = self.student, "ddim"
            self.sample_steps = int(config.distill.student_steps)

    def _code_error_threshold(self, q: float) -> float:
        """The distance (normalized MSE) a candidate may lie from its code's trajectory; 0 = unchecked."""
        if q <= 0:
            return 0.0
        if not self.code_error:
            raise art.ArtifactError("plan.code_error_quantile needs the dataset's code-error table, which this "
                                    "artifact folder lacks: rebuild it with 'mstt-train --assemble'")
        return float(np.interp(q, self.code_error["quantiles"], self.code_error["values"]))

    # ------------------------------------------------------------------ metadata
    def info(self) -> PlannerInfo:
        p = self.config.plan
        return PlannerInfo(
            spec=self.spec, method="mstt", manifest_hash=self.manifest_hash, codebook_size=self.codebook_size,
            needs_mask=True, takes_goal=self.takes_goal, execution=p.execution, replan_every=p.replan_every,
            extra={"n_candidates": p.n_candidates, "max_rounds": p.max_rounds, "data_speed": self.data_speed,
                   "code_error_quantile": p.code_error_quantile, "dataset_id": self.manifest.get("dataset_id"),
                   "code_version": self.manifest.get("code_version"), "device": str(self.device),
                   "sample_dtype": {None: "float32", torch.qint8: "int8"}.get(self._net_dtype, "bfloat16"),
                   "sample_steps": self.sample_steps, "sampler": p.sampler})

    # ------------------------------------------------------------------ mask inference (section 4.3)
    def demo_windows(self, demo: np.ndarray) -> np.ndarray:
        """Every H-window of the demo, at each resampling speed: (W, H, skill_dim)."""
        demo = np.asarray(demo, dtype=np.float64)
        h = self.spec.horizon
        if demo.ndim != 2 or demo.shape[1] != self.spec.skill_dim:
            raise ValueError(f"demo must be (T, {self.spec.skill_dim}), got {tuple(demo.shape)}")
        if not np.isfinite(demo).all():
            raise ValueError("demo holds non-finite numbers")
        speeds = self.config.plan.demo_speeds
        # Resampled demos may have any number of points (two corners make a path); a demo used as
        # given must hold at least one H-window itself.
        if len(demo) < (2 if speeds else h):
            raise ValueError(f"demo has {len(demo)} points; it needs at least "
                             + ("2 (it is resampled by arc length)" if speeds else f"H={h} (plan.demo_speeds is [])"))
        if speeds and not np.linalg.norm(np.diff(demo, axis=0), axis=1).sum() > 0:
            raise ValueError("demo has no length: all its points coincide")
        versions = [resample_polyline(demo, self.data_speed * f) for f in speeds] or [demo]
        out = []
        for d in versions:
            if len(d) < h:   # a short path at this speed: pad with its last point so one window exists
                d = np.concatenate([d, np.repeat(d[-1:], h - len(d), 0)])
            out.append(d[np.arange(len(d) - h + 1)[:, None] + np.arange(h)[None]])
        return np.concatenate(out)

    def demo_tokens(self, demo: np.ndarray) -> np.ndarray:
        win = torch.from_numpy(self.demo_windows(demo)).float().to(self.device)
        return self.tokenizer.tokens(self.tok_norm(win)).cpu().numpy()

    def stay_tokens(self, point: np.ndarray) -> np.ndarray:
        """Tokens that stay at ``point`` (skill_dim,): the token of a window resting there, and every
        code whose decoded trajectory lies within ``plan.stay_radius`` of it (the world's goal radius
        when 0). A demo ends where the task wants the agent to stay."""
        p = torch.as_tensor(np.asarray(point, dtype=np.float32), device=self.device)[None]
        r = self.config.plan.stay_radius or self.spec.goal_radius
        codes = stay_codes(self.tok_norm.inverse(self._code_traj), p, r)[0]
        codes[self.tokenizer.rest_tokens(self.tok_norm(p))[0]] = True
        return np.nonzero(codes.cpu().numpy())[0]

    def encode_demo(self, demo) -> DemoContext:
        """Every H-window of the demo is encoded; the tokens seen are feasible, all others not
        (with ``plan.stay_tokens``, also the tokens that stay at the demo's end point). With
        ``plan.progress_weight`` > 0 the context also keeps the demo polyline, resampled at the data's
        median speed (``progress.demo_guide``), for the demo-progress term of the ranking."""
        demo = np.asarray(demo, dtype=np.float64)
        win = self.demo_windows(demo)
        mask = np.zeros(self.codebook_size, dtype=bool)
        with torch.no_grad():
            t = torch.from_numpy(win).float().to(self.device)
            mask[self.tokenizer.tokens(self.tok_norm(t)).cpu().numpy()] = True
        if self.config.plan.stay_tokens:
            mask[self.stay_tokens(demo[-1])] = True
        guide = demo_guide(demo, self.data_speed) if self.config.plan.progress_weight > 0 else None
        end = demo[-1].astype(np.float32) if self._goal_is_skill else None
        return DemoContext(mask=mask, n_windows=len(win), data=DemoData(guide=guide, end=end))

    # ------------------------------------------------------------------ goals (a goal-conditioned critic)
    def row_goals(self, contexts: Sequence[DemoContext], goals) -> Optional[np.ndarray]:
        """Each row's goal (B, goal_dim) float32: the request's (checked against the spec's goal width
        and bounds), else its demo's last point, else the world's goal; None for a critic of the
        world's fixed goal (which refuses goals)."""
        if not self.takes_goal:
            no_goals(goals, "this mstt critic (trained for the world's fixed goal)")
            return None
        goals = [None] * len(contexts) if goals is None else list(goals)
        if len(goals) != len(contexts):
            raise ValueError(f"plan_batch: {len(goals)} goals for {len(contexts)} states")
        out = np.empty((len(contexts), self.spec.goal_dim), np.float32)
        for i, (c, g) in enumerate(zip(contexts, goals)):
            end = c.data.end if isinstance(c.data, DemoData) else None
            out[i] = self.spec.check_goal(g) if g is not None else end if end is not None else self.spec.goal
        return out

    def demo_to_goal(self, guide: np.ndarray, goal: np.ndarray):
        """(mask, guide) of the demo polyline ``guide`` cut at ``goal`` (``progress.guide_to_goal``), or
        None where the demo ends at the goal anyway; cached per (demo, goal), bounded."""
        def cut_at_goal():
            cut = guide_to_goal(guide, goal, self.spec.goal_radius)
            return None if cut is guide else (np.asarray(self.encode_demo(cut).mask, bool), cut)

        key = (np.asarray(guide, np.float32).tobytes(), np.asarray(goal, np.float32).tobytes())
        return _kept(self._demo_cut, key, cut_at_goal)

    def goal_stay_mask(self, goal: np.ndarray) -> np.ndarray:
        """(L,) bool: the stay tokens of ``goal`` (``stay_tokens``), cached; a request's goal implies staying
        there as a demo's end does."""
        def stay_mask():
            m = np.zeros(self.codebook_size, dtype=bool)
            m[self.stay_tokens(goal)] = True
            return m

        return _kept(self._goal_stay, np.asarray(goal, np.float32).tobytes(), stay_mask, limit=4096)

    def token_paths(self, context: DemoContext) -> np.ndarray:
        """(F, H, skill_dim) float32: the decoded trajectory of each token the demo admits (in token
        order), in the world's skill coordinates: what the demo admits, to draw."""
        idx = torch.as_tensor(np.flatnonzero(np.asarray(context.mask, dtype=bool)), device=self.device)
        with torch.no_grad():
            return self.tok_norm.inverse(self._code_traj[idx]).cpu().numpy().astype(np.float32)

    def _progress(self, state: torch.Tensor, obs: torch.Tensor, guide) -> torch.Tensor:
        """The progress term of ``state``'s (S,) candidates (n, H, S) along ``guide`` (P, d), taken at
        each candidate's state ``plan.replan_every`` steps ahead (where the next decision starts)."""
        a, b = self.spec.skill_slice
        # scored where the next decision will be taken (measured: better than the option's end)
        idx = min(self.config.plan.replan_every, obs.shape[1] - 1)
        reach = 1.5 * self.spec.horizon * self.spec.max_step     # how far along the demo an option can get
        bonus = progress_bonus(state[a:b], obs[:, idx, a:b], self._guide_geometry(guide), self.spec.max_step,
                               reach, self.config.plan.progress_off_weight, self.config.plan.progress_tube)
        # steps at full speed, each worth one step of reward in the critic's scaled units (1 - gamma)
        return self.config.plan.progress_weight * (1.0 - self.spec.gamma) * bonus

    def _guide_geometry(self, guide) -> tuple:
        """``progress.guide_geometry`` of a demo polyline, cached per polyline (every decision along
        one demo ranks against the same one), bounded."""
        g = np.asarray(guide, dtype=np.float32)
        return _kept(self._geo_cache, (g.shape, g.tobytes()),
                     lambda: guide_geometry(torch.tensor(g, device=self.device)))

    def _mask_embeddings(self, masks: np.ndarray, masks_t: torch.Tensor) -> tuple:
        """The critic heads' embeddings (B, mask_emb) of the rows' masks (B, L), cached per set of
        masks (a client's decisions along one demo share them), bounded."""
        key = (masks.shape, np.packbits(masks).tobytes(), weights_key(self.critic.q1.mask_net),
               weights_key(self.critic.q2.mask_net))

        def embed():
            maskf = masks_t.float()
            return self.critic.q1.embed(maskf), self.critic.q2.embed(maskf)

        return _kept(self._emb_cache, key, embed)

    # ------------------------------------------------------------------ option selection (Algorithm 2)
    def _noise(self, seeds: Sequence[Optional[int]], n: int) -> torch.Tensor:
        """Sampler noise (draws, B*n, x_dim), as many draws per row as ``plan.sampler`` takes
        (``OptionDiffuser.noise_slices``): per-request seeded so results do not depend on batching
        (drawn on the CPU, so a seed gives the same candidates on every device)."""
        shape = (self.diffuser.noise_slices(self.sample_steps, self.chain_sampler), n, self.diffuser.x_dim)
        parts = []
        for sd in seeds:
            g = torch.Generator().manual_seed(int(sd)) if sd is not None else self._rng
            parts.append(torch.randn(shape, generator=g))
        return torch.cat(parts, 1).to(self.device)

    @torch.no_grad()
    def _candidates(self, states: torch.Tensor, noise: torch.Tensor):
        """Sample options at ``states`` (B, S) raw -> (obs, actions, tokens, code errors)."""
        x = self.sampling_model.sample(self.obs_norm(states), noise=noise, net_dtype=self._net_dtype,
                                       steps=self.sample_steps, sampler=self.chain_sampler)
        obs, act = self.codec.decode(x, states)
        a, b = self.spec.skill_slice
        skill = self.tok_norm(obs[..., a:b])
        tokens = self.tokenizer.tokens(skill)
        code_err = code_distance(skill, tokens, self._code_traj) if self.max_code_error > 0 else None
        return obs, act.clamp(-1.0, 1.0), tokens, code_err

    def compose_q(self, heads: torch.Tensor, obs: torch.Tensor, goal: Optional[torch.Tensor] = None) -> torch.Tensor:
        """``critic.known_reward``: Q from the heads' output and the candidates' own states (B, H, S),
        by the rule training uses (``known_reward_terms``); rewards against ``goal`` (B, goal_dim) raw,
        one per candidate, for a goal-conditioned critic, else against the world's goal."""
        if goal is None:
            a, b = self.spec.skill_slice
            rew = torch.from_numpy(np.asarray(self.spec.reward(obs[..., a:b].cpu().numpy()), dtype=np.float32))
            rew = rew.to(self.device)
        else:
            rew = goal_rewards(obs, goal[:, None], self.spec)
        absorb = self.reward_max if self.config.critic.absorb_best_reward else None
        known, absorbed, tail = known_reward_terms(rew, self.spec.gamma, absorb)
        return compose_q(heads, known, absorbed, tail)

    @torch.inference_mode()        # less per-operation overhead than no_grad (nothing here is trained)
    def plan_batch(self, states, contexts: Sequence[DemoContext], seeds=None, n_candidates: Optional[int] = None,
                   goals=None, candidates: bool = False) -> List[dict]:
        """Algorithm 2 for B states at once. A context's guide (``encode_demo``'s demo polyline)
        adds the demo-progress term to the ranking of the feasible candidates."""
        t0 = time.perf_counter()
        dev = self.device
        states = torch.as_tensor(np.asarray(states, dtype=np.float32)).reshape(-1, self.spec.state_dim).to(dev)
        bsz = len(states)
        contexts = check_contexts(contexts, bsz, self.codebook_size)
        goal_np = self.row_goals(contexts, goals)
        masks = np.stack([np.asarray(c.mask, dtype=bool) for c in contexts])
        use_guide = self.config.plan.progress_weight > 0
        guides = [c.data.guide if use_guide and isinstance(c.data, DemoData) else None for c in contexts]
        for i, g in enumerate(goals or []):
            if g is None or not self._goal_is_skill:
                continue
            # a request's own goal on the way of a demo that goes on past it: the demo up to the goal
            # (its mask and its guide), else the driving past it stays feasible and the agent follows
            if isinstance(contexts[i].data, DemoData) and contexts[i].data.guide is not None:
                cut = self.demo_to_goal(contexts[i].data.guide, goal_np[i])
                if cut is not None:
                    masks[i] = cut[0]
                    guides[i] = cut[1] if use_guide else None
            if self.config.plan.stay_tokens:      # staying at the request's goal is admitted too
                masks[i] |= self.goal_stay_mask(goal_np[i])
        masks_t = torch.as_tensor(masks).to(dev)
        n = int(n_candidates or self.config.plan.n_candidates)
        seeds = seed_list(seeds, bsz)
        s_n = self.obs_norm(states)
        goal_raw = goal_n = None
        if goal_np is not None:     # Q(s, o, m, g): the critic's per-row input carries the goal
            goal_raw = torch.as_tensor(goal_np).to(dev)
            goal_n = normalize_goal(goal_raw, self.obs_norm, self.spec)
            s_n = goal_state_input(s_n, goal_n)
        emb = self._mask_embeddings(masks, masks_t)
        best = [None] * bsz
        pending = list(range(bsz))
        rounds = [0] * bsz
        n_feasible = [0] * bsz
        n_sampled = [0] * bsz
        last = {}
        for rnd in range(self.config.plan.max_rounds):
            if not pending:
                break
            if len(pending) == bsz:         # every row (the first round): the batch's tensors as they are
                r_states, r_s_n, r_emb, r_masks, r_goal_n, r_goal_raw = states, s_n, emb, masks_t, goal_n, goal_raw
            else:
                rows = torch.tensor(pending, device=dev)
                r_states, r_s_n, r_masks = states[rows], s_n[rows], masks_t[rows]
                r_emb = (emb[0][rows], emb[1][rows])
                r_goal_n = None if goal_n is None else goal_n[rows]
                r_goal_raw = None if goal_raw is None else goal_raw[rows]
            rseeds = [None if seeds[i] is None else int(seeds[i]) * 1000 + rnd for i in pending]
            noise = self._noise(rseeds, n)
            # one state: its row broadcast to the n candidates (the same values as repeated rows)
            cand_states = r_states.expand(n, -1) if len(pending) == 1 else r_states.repeat_interleave(n, 0)
            obs, act, tok, code_err = self._candidates(cand_states, noise)
            feas = r_masks.gather(1, tok.view(len(pending), n))          # (rows, n): the token is in the mask
            if code_err is not None:          # the token must also describe the candidate well
                feas &= (code_err <= self.max_code_error).view(len(pending), n)
            # Q (and the ranking) only where it can matter: the feasible candidates, and in the last
            # round every candidate of a row that has none (its fallback ranks them all)
            need = feas
            if rnd == self.config.plan.max_rounds - 1:
                need = feas.clone()
                need[~feas.any(1)] = True
            sel = need.flatten().nonzero().squeeze(1)          # row-major: each row's candidates in one run
            group = None if len(pending) == 1 else sel // n
            obs_sel = obs[sel]
            feat = option_features(self.obs_norm(obs_sel), self.spec.skill_slice)
            g_sel = None
            if r_goal_n is not None:       # one row: its goal broadcast to its candidates
                feat = goal_option_features(feat, r_goal_n if group is None else r_goal_n[group], self.spec)
                g_sel = r_goal_raw if group is None else r_goal_raw[group]
            q_sel = self.critic.q_min_grouped(r_s_n, feat, r_emb, group=group)
            if self.config.critic.known_reward:     # the option's own rewards, from its states
                q_sel = self.compose_q(q_sel, obs_sel, g_sel)
            q = torch.full((len(pending) * n,), float("-inf"), device=dev)
            q[sel] = q_sel
            q = q.view(len(pending), n)
            counts = need.sum(1).tolist()                   # how many of sel are each row's
            n_feas = counts if need is feas else feas.sum(1).tolist()
            still = []
            off = 0
            for j, i in enumerate(pending):
                rounds[i] = rnd + 1
                n_sampled[i] += n
                nf = int(n_feas[j])
                n_feasible[i] += nf
                run = slice(off, off + counts[j])           # this row's part of sel
                off += counts[j]
                # the ranking: Q, plus demo progress where the row has a guide
                score = q[j]
                if guides[i] is not None and counts[j]:
                    idx = sel if len(pending) == 1 else sel[run] - j * n      # this row's candidates
                    score = score.index_add(0, idx, self._progress(states[i], obs_sel[run], guides[i]))
                last[i] = (j, obs, act, tok, q, score, feas)
                if nf:
                    # q is -inf outside ``need``, and a row with a feasible candidate needs exactly its
                    # feasible ones: the argmax is over them
                    k = int(score.argmax())
                    best[i] = (obs[j * n + k], act[j * n + k], int(tok[j * n + k]), float(q[j, k]), None, k)
                else:
                    still.append(i)
            pending = still
        for i in pending:       # no feasible candidate after K rounds: a defined, reported fallback
            j, obs, act, tok, q, score, _ = last[i]
            obs, act, tok, q = obs[j * n:(j + 1) * n], act[j * n:(j + 1) * n], tok[j * n:(j + 1) * n], q[j]
            if not masks_t[i].any():
                k, why = int(score.argmax()), "empty_mask"
            else:
                a, b = self.spec.skill_slice
                cand = self.tok_norm(obs[..., a:b])                                  # (n, H, d)
                codes = self._code_traj[masks_t[i]]                                  # (F, H, d)
                d = ((cand[:, None] - codes[None]) ** 2).mean((-1, -2)).min(1).values
                # the candidates nearest to a feasible code (closest quarter), then the best by Q among them
                near = d <= torch.quantile(d, self.config.plan.fallback_quantile)
                k, why = int(score.masked_fill(~near, float("-inf")).argmax()), "nearest_feasible_code"
            best[i] = (obs[k], act[k], int(tok[k]), float(q[k]), why, k)
        dt = (time.perf_counter() - t0) * 1000
        out = []
        for i in range(bsz):
            obs, act, tok, q, why, k = best[i]
            row = {"observations": obs.cpu().numpy().astype(np.float32),
                   "actions": act.cpu().numpy().astype(np.float32),
                   "token": tok, "q": q, "n_feasible": n_feasible[i], "fallback": why,
                   "diagnostics": {"rounds": rounds[i], "n_sampled": n_sampled[i],
                                   "rejection_rate": 1 - n_feasible[i] / max(1, n_sampled[i]),
                                   "batch_size": bsz, "plan_ms": dt}}
            if candidates:          # the last round's candidates of this row, as ranked
                j, c_obs, _, c_tok, c_q, _, c_feas = last[i]
                rs = slice(j * n, (j + 1) * n)
                c_obs, c_tok, c_q, c_feas = c_obs[rs], c_tok[rs], c_q[j], c_feas[j]
                qn = c_q.cpu().numpy().astype(np.float32)
                row["candidates"] = {"observations": c_obs.cpu().numpy().astype(np.float32),
                                     "tokens": c_tok.cpu().numpy().astype(np.int64),
                                     "feasible": c_feas.cpu().numpy().astype(bool),
                                     "q": np.where(np.isfinite(qn), qn, np.nan).astype(np.float32), "chosen": int(k)}
            out.append(row)
        return out

    def warmup(self, calls: int = 3) -> None:
        """A few seeded decisions at the data's mean state under an all-open mask, so that the
        first requests do not pay for compiling the TorchScript functions and for their first,
        profiled runs (about 60 ms here). Touches no state a later decision depends on."""
        state = self.obs_norm.mean.cpu().numpy()
        a, b = self.spec.skill_slice
        guide = None
        if self.config.plan.progress_weight > 0:      # a short straight demo from there
            start = state[a:b].astype(np.float64)
            step = np.zeros_like(start)
            step[0] = self.spec.max_step * self.spec.horizon
            guide = demo_guide(np.stack([start, start + step]), self.data_speed)
        ctx = DemoContext(mask=np.ones(self.codebook_size, dtype=bool), n_windows=0, data=DemoData(guide=guide))
        for i in range(calls):
            self.plan(state, ctx, seed=i)


def load_planner(path, plan_overrides: Optional[dict] = None, device: str = "cpu") -> Planner:
    """Load (and verify) an artifact folder written by ``mstt-train``.

    ``plan_overrides`` changes test-time settings only (``PlanConfig`` fields, e.g. n_candidates).
    """
    from planner_server.components.config import plan_overrides as apply_plan
    from planner_server.methods.mstt.models import load_components
    from shared.specs import WorldSpec

    from planner_server.devices import resolve_device

    device = resolve_device(device)
    path = Path(path)
    manifest = art.verify(path)
    cfg_all = art.load_config(path)
    cfg = apply_plan(MSTTConfig.from_dict(cfg_all["mstt"]), plan_overrides)
    spec = WorldSpec.from_dict(cfg_all["spec"])
    names = ["tokenizer", "diffuser", "critic"] + (["student"] if "student.safetensors" in manifest["files"] else [])
    tensors = {name: art.load_tensors(path, name) for name in names}
    c = load_components(cfg, spec, tensors, critic_option_dim=int(cfg_all["critic_option_dim"]), where=str(path))
    return Planner(spec, cfg, c.tokenizer, c.tok_norm, c.diffuser, c.obs_norm, c.codec, c.critic,
                   data_speed=float(cfg_all["data_speed"]), manifest_hash=art.manifest_hash(path), path=path,
                   manifest=manifest, code_error=cfg_all.get("code_error"), reward_max=cfg_all.get("reward_max"),
                   device=device, student=c.student)
