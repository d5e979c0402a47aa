"""The pixel planner: satisfies the planner contract of ``planner_server/methods/base.py``.

- ``encode_demo(demo)``: demo frames (T, 12288) or (T, 64, 64, 3) -> latents -> every H-window's
  token is feasible (section 4.3).
- ``plan_batch``: per state, the frame's latent; the option generator proposes the ``n_candidates``
  dataset options starting nearest in latent space (drawn by the request's seed when the pool,
  ``min_pool`` nearest or all within ``pool_radius``, is larger; widened x4 per round while none is
  feasible); the mask filters them by token; the masked critic (the masked backup's fixed point on
  the option graph for this mask, solved once per mask and cached) picks the best.
  ``select = "nearest"`` instead lets the ``k_feasible`` nearest feasible options compete.
- A plan's ``observations`` are the option's **latents** (H, latent_dim) — the encoded frames the
  option is expected to see — not pixels; ``info()["option_obs_dim"]`` says so. ``actions`` are
  one-hot rows (H, 3).
"""
from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import List, Optional, Sequence

import numpy as np
import torch

from planner_server import artifacts as art
from planner_server.methods.base import BasePlanner, DemoContext, PlannerInfo, check_contexts, no_goals, seed_list
from planner_server.components.config import plan_overrides
from planner_server.components.frames import FrameEncoder, as_frames
from planner_server.methods.mstt_visual.config import PIXEL_GRID, VisualConfig
from planner_server.methods.mstt_visual.model import coarser, masked_values, pooled_frames, ranked
from planner_server.components.tokenizer import SkillTokenizer   # the same VQ-VAE as MSTT
from shared.specs import WorldSpec

METHOD_NAME = "mstt_visual"
COMPONENTS = ("encoder", "tokenizer", "critic")
OPTIONAL = ("frames",)      # each option's start frame block-summed (plan.retrieval = pixels); older artifacts lack it


class VisualPlanner(BasePlanner):
    def __init__(self, spec: WorldSpec, cfg: VisualConfig, encoder: FrameEncoder, mean: np.ndarray, std: np.ndarray,
                 tokenizer: SkillTokenizer, tables: dict, manifest_hash: str = "", manifest: Optional[dict] = None,
                 path: Optional[Path] = None, mask_cache: int = 64, frames: Optional[dict] = None):
        self.spec, self.config = spec, cfg
        self.encoder, self.tokenizer = encoder.eval(), tokenizer.eval()
        self.mean, self.std = mean.astype(np.float32), std.astype(np.float32)
        self.z = tables["z"].astype(np.float32)
        self.starts = tables["starts"]
        self.tokens = tables["tokens"]
        self.actions = tables["actions"]
        self.ret = tables["ret"]
        self.terminal = tables["terminal"].astype(bool)
        self.succ = tables["succ"]
        self.z_start = self.z[self.starts]
        self.step_scale = float(tables["step_scale"][0]) if "step_scale" in tables else 0.0
        self.codebook_size = int(tokenizer.codebook_size)
        self.manifest_hash, self.manifest, self.path = manifest_hash, manifest or {}, path
        self._values: "OrderedDict[bytes, np.ndarray]" = OrderedDict()
        self._cache = mask_cache
        self.gamma_h = cfg.gamma ** cfg.horizon
        self.pix = None
        if frames is not None:
            self.pix = coarser(frames["pix"], PIXEL_GRID, cfg.plan.pixel_grid)     # (n_options, g*g*3) int64
            self.pix_step = float(frames["pix_step"][0]) * (PIXEL_GRID / cfg.plan.pixel_grid) ** 2
        if cfg.plan.retrieval == "auto":
            cfg.plan.retrieval = "pixels" if self.pix is not None else "latent"
        if cfg.plan.retrieval == "pixels" and self.pix is None:
            raise ValueError("plan.retrieval=pixels needs the options' start frames (frames.safetensors), which "
                             "these artifacts do not keep: retrain them, or use plan.retrieval=latent")

    # ------------------------------------------------------------------ contract
    def info(self) -> PlannerInfo:
        p = self.config.plan
        return PlannerInfo(spec=self.spec, method=METHOD_NAME, manifest_hash=self.manifest_hash,
                           codebook_size=self.codebook_size, needs_mask=True, execution="open_loop",
                           replan_every=p.replan_every, option_obs_dim=int(self.z.shape[1]),
                           extra={"n_candidates": p.n_candidates, "max_rounds": p.max_rounds, "option_obs": "latent",
                                  "discrete_actions": True, "dataset_id": self.manifest.get("dataset_id"),
                                  "retrieval": p.retrieval, "ties": p.ties})

    def latents(self, frames) -> np.ndarray:
        a = as_frames(frames, self.spec.state_dim)
        with torch.no_grad():
            z = self.encoder(torch.as_tensor(a)).numpy()
        return (z - self.mean) / self.std

    def demo_tokens(self, demo) -> np.ndarray:
        H = self.spec.horizon
        z = self.latents(demo)
        if len(z) < H:
            raise ValueError(f"demo has {len(z)} frames, at least H={H} are needed")
        w = np.stack([z[k:k + H] for k in range(len(z) - H + 1)])
        return self.tokenizer.tokens(torch.as_tensor(w)).numpy()

    def encode_demo(self, demo) -> DemoContext:
        """Every H-window of the demo's latents is tokenized; the tokens seen are feasible."""
        tokens = self.demo_tokens(demo)
        m = np.zeros(self.codebook_size, bool)
        m[tokens] = True
        return DemoContext(mask=m, n_windows=len(tokens))

    def values(self, mask: np.ndarray) -> np.ndarray:
        """Q_m of every dataset option (cached per mask)."""
        key = np.packbits(mask.astype(bool)).tobytes()
        if key in self._values:
            self._values.move_to_end(key)
            return self._values[key]
        v = masked_values(self.succ, self.tokens, self.ret, self.terminal, mask.astype(bool), self.gamma_h)
        self._values[key] = v
        if len(self._values) > self._cache:
            self._values.popitem(last=False)
        return v

    def plan_batch(self, states, contexts, seeds: Optional[Sequence[Optional[int]]] = None,
                   n_candidates: Optional[int] = None, goals=None, candidates: bool = False) -> List[dict]:
        no_goals(goals, METHOD_NAME)
        states = np.asarray(states)
        masks = np.stack([np.asarray(c.mask, dtype=bool)
                          for c in check_contexts(contexts, len(states), self.codebook_size)])
        p = self.config.plan
        n = int(n_candidates or p.n_candidates)
        if p.retrieval == "pixels":       # exact integers: the same distances and order on every CPU
            q = coarser(pooled_frames(as_frames(states, self.spec.state_dim), PIXEL_GRID), PIXEL_GRID, p.pixel_grid)
            d = np.stack([((self.pix - row[None]) ** 2).sum(1) for row in q])      # (B, n_options) int64
            scale = self.pix_step
        else:
            z = self.latents(states)
            d = ((z[:, None, :] - self.z_start[None]) ** 2).sum(-1)          # (B, n_options)
            scale = self.step_scale
        seeds = seed_list(seeds, len(states))
        N = d.shape[1]
        outs = []
        for b in range(len(states)):
            rng = np.random.default_rng(seeds[b])
            db = d[b]
            order = ranked(db, p.ties, rng)
            rank = np.empty(N, np.int64)
            rank[order] = np.arange(N)
            mask = masks[b]
            q_all = self.values(mask)
            feas_all = mask[self.tokens]
            # the pool: options starting where this state is (within pool_radius steps of driving),
            # at most ``pool``, at least ``min_pool``
            close = int(np.searchsorted(db[order], (p.pool_radius * scale) ** 2))
            pool = int(np.clip(close, p.min_pool, max(p.pool, n)))
            fallback, chosen, n_feas, cand = None, None, 0, None
            if p.select == "nearest":
                # the generator's options in order of distance, filtered by the mask: the k nearest
                # feasible compete (looking farther only until k are found, at most 4^max_rounds pools)
                lim = min(N, max(p.pool, n) * 4 ** p.max_rounds)
                near = order[:lim]
                if p.reach > 0:       # only options that start about where the agent is
                    near = near[np.sqrt(db[near]) <= np.sqrt(db[near[0]]) + p.reach * scale]
                fe = near[feas_all[near]]
                k = self._with_ties(db, fe, max(1, p.k_feasible)) if p.pool_ties else max(1, p.k_feasible)
                feas = fe[:k]
                cand, n_feas = near, len(feas)
                if n_feas:
                    chosen = self._select(feas, q_all[feas], db, rng, p.temperature, None if p.ties == "sort" else rank)
                elif p.reach > 0 and q_all[near].max() > 0:
                    # none of them is admitted: the one whose masked Q (its admitted continuation) is best
                    chosen, fallback = self._select(near, q_all[near], db, rng, 0.0,
                                                    None if p.ties == "sort" else rank), "near_infeasible"
            for _ in range(0 if p.select == "nearest" else 1 + p.max_rounds):
                m = self._with_ties(db, order, pool) if p.pool_ties else min(pool, N)
                near = order[:m]
                # options tied with the pool's last one do not make the pool a draw
                cand = near if len(near) <= max(n, m if pool <= n else n) else np.sort(rng.choice(near, n, replace=False))
                feas = cand[feas_all[cand]]
                n_feas = len(feas)
                if n_feas:
                    chosen = self._select(feas, q_all[feas], db, rng, p.temperature, None if p.ties == "sort" else rank)
                    break
                pool *= 4
            if chosen is None:
                if mask.any():
                    fallback = "nearest_feasible_start"
                    f = np.nonzero(feas_all)[0]
                    chosen = f[np.argmin(db[f])] if p.ties == "sort" else f[np.lexsort((rank[f], db[f]))[0]]
                else:
                    fallback = "empty_mask"
                    chosen = cand[np.argmax(q_all[cand])]
            t = int(self.starts[chosen])
            H = self.spec.horizon
            acts = np.zeros((H, self.spec.action_dim), np.float32)
            acts[np.arange(H), self.actions[chosen]] = 1.0
            row = {"observations": self.z[t + 1:t + H + 1].astype(np.float32), "actions": acts,
                   "token": int(self.tokens[chosen]), "q": float(q_all[chosen]), "n_feasible": int(n_feas),
                   "fallback": fallback,
                   "diagnostics": {"n_sampled": int(len(cand)), "option_index": int(chosen),
                                   "start_distance": float(np.sqrt(db[chosen])),
                                   "retrieval": p.retrieval}}
            if candidates:      # the proposed options (their latents), the mask's verdict and Q
                starts = self.starts[cand]
                row["candidates"] = {
                    "observations": self.z[starts[:, None] + 1 + np.arange(H)].astype(np.float32),
                    "tokens": self.tokens[cand].astype(np.int64), "feasible": feas_all[cand].astype(bool),
                    "q": q_all[cand].astype(np.float32),
                    "chosen": int(np.flatnonzero(cand == chosen)[0]) if (cand == chosen).any() else -1}
            outs.append(row)
        return outs

    @staticmethod
    def _with_ties(dist: np.ndarray, ordered: np.ndarray, k: int) -> int:
        """How many of ``ordered`` (nearest first) the first ``k`` become when every option exactly as
        near as the k-th joins them (options that start on the same frame come as a group or not at all)."""
        k = min(k, len(ordered))
        if k == 0:
            return 0
        last = dist[ordered[k - 1]]
        while k < len(ordered) and dist[ordered[k]] == last:
            k += 1
        return k

    @staticmethod
    def _select(feas: np.ndarray, q: np.ndarray, dist: np.ndarray, rng, temperature: float,
                rank: Optional[np.ndarray] = None) -> int:
        """argmax Q (ties: the nearest start, then the first in ``rank``), or with ``temperature`` > 0 a
        softmax over Q relative to the best: near-best options share the choice, so a frame where the
        best option does not move the agent (a wall) is left by another at the next decision."""
        if temperature > 0 and q.max() > 0:
            w = np.exp((q / q.max() - 1.0) / temperature)
            return int(feas[rng.choice(len(feas), p=w / w.sum())])
        best = feas[q >= q.max() - 1e-12]
        if rank is None:                # the old rule: the first nearest in the candidates' order
            return int(best[np.argmin(dist[best])])
        return int(best[np.lexsort((rank[best], dist[best]))[0]])


def load(path, overrides: Optional[dict] = None) -> VisualPlanner:
    path = Path(path)
    cfg_all, tensors, manifest = art.read_method_artifacts(path, METHOD_NAME, COMPONENTS)
    cfg = plan_overrides(VisualConfig.from_dict(cfg_all["config"]), overrides)
    spec = WorldSpec.from_dict(cfg_all["spec"])
    et, tt, ct = (tensors[n] for n in COMPONENTS)
    enc = art.load_weights(FrameEncoder(cfg.encoder.latent_dim, cfg.encoder.width), et, "model", path)
    tok = SkillTokenizer(cfg.horizon, cfg.encoder.latent_dim, hidden=cfg.tokenizer.hidden, quantizer="vq",
                         codebook_size=cfg.tokenizer.codebook_size, latent_dim=cfg.tokenizer.latent_dim)
    art.load_weights(tok, tt, "model", path)
    tables = {k: v.numpy() for k, v in ct.items()}
    frames = None
    if "frames.safetensors" in manifest.get("files", {}):
        frames = {k: v.numpy() for k, v in art.load_tensors(path, "frames").items()}
    return VisualPlanner(spec, cfg, enc, et["norm.mean"].numpy(), et["norm.std"].numpy(), tok, tables,
                         manifest_hash=art.manifest_hash(path), manifest=manifest, path=path, frames=frames)
