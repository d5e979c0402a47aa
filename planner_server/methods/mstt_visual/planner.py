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
from planner_server.methods.mstt_visual.config import VisualConfig
from planner_server.methods.mstt_visual.model import masked_values
from planner_server.components.tokenizer import SkillTokenizer   # the same VQ-VAE as MSTT
from shared.specs import WorldSpec

METHOD_NAME = "mstt_visual"
COMPONENTS = ("encoder", "tokenizer", "critic")


class VisualPlanner(BasePlanner):
    def __init__(self, spec: WorldSpec, cfg: VisualConfig, encoder: FrameEncoder, mean: np.ndarray, std: np.ndarray,
                 tokenizer: SkillTokenizer, tables: dict, manifest_hash: str = "", manifest: Optional[dict] = None,
                 path: Optional[Path] = None, mask_cache: int = 64):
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

    # ------------------------------------------------------------------ contract
    def info(self) -> PlannerInfo:
        p = self.config.plan
        return PlannerInfo(spec=self.spec, method=METHOD_NAME, manifest_hash=self.manifest_hash,
                           codebook_size=self.codebook_size, needs_mask=True, execution="open_loop",
                           replan_every=p.replan_every, option_obs_dim=int(self.z.shape[1]),
                           extra={"n_candidates": p.n_candidates, "max_rounds": p.max_rounds, "option_obs": "latent",
                                  "discrete_actions": True, "dataset_id": self.manifest.get("dataset_id")})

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
        z = self.latents(states)
        d = ((z[:, None, :] - self.z_start[None]) ** 2).sum(-1)          # (B, n_options)
        order = np.argsort(d, axis=1)
        seeds = seed_list(seeds, len(states))
        outs = []
        for b in range(len(states)):
            rng = np.random.default_rng(seeds[b])
            mask = masks[b]
            q_all = self.values(mask)
            feas_all = mask[self.tokens]
            # the pool: options starting where this state is (within pool_radius steps of driving),
            # at most ``pool``, at least ``min_pool``
            close = int(np.searchsorted(d[b, order[b]], (p.pool_radius * self.step_scale) ** 2))
            pool = int(np.clip(close, p.min_pool, max(p.pool, n)))
            fallback, chosen, n_feas, cand = None, None, 0, None
            if p.select == "nearest":
                # the generator's options in order of distance, filtered by the mask: the k nearest
                # feasible compete (looking farther only until k are found, at most 4^max_rounds pools)
                lim = min(order.shape[1], max(p.pool, n) * 4 ** p.max_rounds)
                near = order[b, :lim]
                feas = near[feas_all[near]][:max(1, p.k_feasible)]
                cand, n_feas = near, len(feas)
                if n_feas:
                    chosen = self._select(feas, q_all[feas], d[b], rng, p.temperature)
            for _ in range(0 if p.select == "nearest" else 1 + p.max_rounds):
                near = order[b, :min(pool, order.shape[1])]
                cand = near if len(near) <= n else np.sort(rng.choice(near, n, replace=False))
                feas = cand[feas_all[cand]]
                n_feas = len(feas)
                if n_feas:
                    chosen = self._select(feas, q_all[feas], d[b], rng, p.temperature)
                    break
                pool *= 4
            if chosen is None:
                if mask.any():
                    fallback = "nearest_feasible_start"
                    f = np.nonzero(feas_all)[0]
                    chosen = f[np.argmin(d[b, f])]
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
                                   "start_distance": float(np.sqrt(d[b, chosen]))}}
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
    def _select(feas: np.ndarray, q: np.ndarray, dist: np.ndarray, rng, temperature: float) -> int:
        """argmax Q (ties: the nearest start), or with ``temperature`` > 0 a softmax over Q relative to
        the best: near-best options share the choice, so a frame where the best option does not move
        the agent (a wall) is left by another at the next decision."""
        if temperature > 0 and q.max() > 0:
            w = np.exp((q / q.max() - 1.0) / temperature)
            return int(feas[rng.choice(len(feas), p=w / w.sum())])
        best = feas[q >= q.max() - 1e-12]
        return int(best[np.argmin(dist[best])])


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
    return VisualPlanner(spec, cfg, enc, et["norm.mean"].numpy(), et["norm.std"].numpy(), tok, tables,
                         manifest_hash=art.manifest_hash(path), manifest=manifest, path=path)
