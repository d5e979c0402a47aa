"""Training MSTT on pixels: frame encoder -> skill tokenizer on H-frame windows -> option graph and
masked critic tables. Everything is learned from the frames, actions and rewards of the dataset;
no position is read.

Stages and their outputs (tensors for safetensors):

1. ``encoder``: the CNN (``components.frames.FrameEncoder``) trained on reconstruction + inverse dynamics;
   the dataset's latents z (N+1, d), normalized by their mean/std.
2. ``tokenizer``: an EMA-VQ ``SkillTokenizer`` over windows of H consecutive latents.
3. ``critic``: every dataset window is an option (its H actions, its latents, its token, its
   discounted reward). Its successors are the ``bank`` options starting nearest (in latent space)
   to where it ends — the continuation the data shows is always one of them. The masked critic of
   a mask is the fixed point of the masked backup on this graph (``model.masked_values``), solved
   exactly when a mask is first used; the tables it needs are stored.
4. ``frames``: each option's start frame block-summed to 8 x 8 x 3 (exact integers), for
   ``plan.retrieval = pixels``.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch

from planner_server import artifacts as art
from planner_server.components.config import resolve
from planner_server.components.frames import encode_frames, train_encoder
from planner_server.components.tokenizer import SkillTokenizer   # the same VQ-VAE as MSTT
from planner_server.components.training import progress_bar
from planner_server.methods.mstt_visual.config import TokenizerConfig, VisualConfig
from planner_server.methods.mstt_visual.config import PIXEL_GRID
from planner_server.methods.mstt_visual.model import option_tables, pooled_frames

METHOD_NAME = "mstt_visual"


def make_config(args, spec, world_preset=None) -> VisualConfig:
    """The run's configuration: the defaults (``--tiny``: the tiny ones) with the world's horizon,
    discount and the run's seed, then the world's preset, then ``--set``."""
    cfg = resolve(VisualConfig, args, world_preset)
    cfg.seed = int(getattr(args, "seed", 0) or 0)
    cfg.horizon = spec.horizon
    cfg.gamma = spec.gamma
    return cfg.validate()


def train(args, spec, data, world_preset=None) -> dict:
    """``mstt-train --method mstt_visual``: the whole pipeline into an artifact folder."""
    torch.set_num_threads(max(1, int(getattr(args, "threads", 1) or 1)))
    if not spec.obs_shape:
        raise ValueError(f"{METHOD_NAME} needs an image world (WorldSpec.obs_shape), {spec.name} has none")
    if data.rewards is None or len(data.rewards) != data.n_steps:
        raise ValueError(f"{getattr(args, 'data', 'the dataset')}: no per-step rewards (re-collect it)")
    cfg = make_config(args, spec, world_preset)
    show = not getattr(args, "quiet", False)
    t0 = time.perf_counter()
    out = train_all(data.observations, data.actions, data.rewards, data.valid, cfg, progress=show,
                    log=(lambda s: print(s, file=sys.stderr)) if show else None)
    out["timings"]["total_s"] = round(time.perf_counter() - t0, 2)
    config = {"method": METHOD_NAME, "spec": spec.to_dict(), "config": cfg.to_dict(),
              "stats": out["stats"], "timings": out["timings"]}
    path = art.write_artifacts(Path(args.out), config, out["tensors"],
                               manifest_extra={"dataset_id": data.meta.get("dataset_id"),
                                               "dataset_sha256": data.meta.get("content_sha256"),
                                               "seed": cfg.seed, "method": METHOD_NAME})
    return {"out": str(path), "timings": out["timings"], "stats": out["stats"]}


def window_index(valid: np.ndarray, horizon: int) -> np.ndarray:
    """Starts t whose H steps are valid (so latents t..t+H exist and chain)."""
    ok = valid.astype(np.int64)
    c = np.concatenate([[0], np.cumsum(ok)])
    t = np.arange(0, len(valid) - horizon + 1)
    return t[(c[t + horizon] - c[t]) == horizon]


def train_tokenizer(z: np.ndarray, starts: np.ndarray, horizon: int, cfg: TokenizerConfig, seed: int,
                    progress: bool = True) -> tuple:
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed + 1)
    tok = SkillTokenizer(horizon, z.shape[1], hidden=cfg.hidden, quantizer="vq",
                         codebook_size=cfg.codebook_size, latent_dim=cfg.latent_dim)
    opt = torch.optim.Adam(tok.parameters(), lr=cfg.lr)
    zt = torch.as_tensor(z)
    ar = torch.arange(horizon)
    st = torch.as_tensor(starts)
    bar = progress_bar(cfg.steps, "tokenizer", progress, unit="step")
    stats = {}
    for step in range(cfg.steps):
        b = st[torch.randint(len(st), (cfg.batch,), generator=g)]
        out = tok(zt[b[:, None] + ar])
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        if step % 50 == 0 or step == cfg.steps - 1:
            stats = {"recon_loss": round(float(out["recon_loss"].detach()), 5)}
            bar.set_postfix(**stats)
        bar.update(1)
    bar.close()
    tokens = tok.tokens(zt[st[:, None] + ar]).numpy()
    used = np.bincount(tokens, minlength=tok.codebook_size)
    p = used / used.sum()
    stats.update(codes_used=int((used > 0).sum()), perplexity=round(float(np.exp(-(p[p > 0] * np.log(p[p > 0])).sum())), 2))
    return tok, tokens, stats


def frame_table(frames: np.ndarray, starts: np.ndarray) -> dict:
    """Each option's start frame block-summed to PIXEL_GRID^2 x 3 (uint16: exact; ``plan.retrieval =
    pixels``) and the pixel distance one step of driving moves (median), the scale of pool_radius there."""
    pix = pooled_frames(frames[starts], PIXEL_GRID)
    step = float(np.median(np.sqrt(((pooled_frames(frames[starts + 1], PIXEL_GRID) - pix) ** 2).sum(1))))
    return {"pix": pix.astype(np.uint16), "pix_step": np.array([step])}


def train_all(frames: np.ndarray, actions_onehot: np.ndarray, rewards: np.ndarray, valid: np.ndarray,
              cfg: VisualConfig, progress: bool = True, log: Optional[Callable[[str], None]] = None) -> dict:
    """The whole pipeline on arrays; returns tensors per component, stats and timings."""
    log = log or (lambda s: None)
    frames = np.ascontiguousarray(frames, dtype=np.uint8)
    acts = np.asarray(actions_onehot).argmax(1)
    timings, stats = {}, {}
    t0 = time.perf_counter()
    enc, stats["encoder"] = train_encoder(frames, acts, valid, cfg.encoder, cfg.seed, progress)
    z_raw = encode_frames(enc, frames)
    mean, std = z_raw.mean(0), z_raw.std(0) + 1e-6
    z = (z_raw - mean) / std
    timings["encoder_s"] = round(time.perf_counter() - t0, 2)
    log(f"encoder: {stats['encoder']} in {timings['encoder_s']} s")
    t0 = time.perf_counter()
    starts = window_index(valid, cfg.horizon)
    tok, tokens, stats["tokenizer"] = train_tokenizer(z, starts, cfg.horizon, cfg.tokenizer, cfg.seed, progress)
    timings["tokenizer_s"] = round(time.perf_counter() - t0, 2)
    log(f"tokenizer: {stats['tokenizer']} in {timings['tokenizer_s']} s")
    t0 = time.perf_counter()
    tab = option_tables(z, acts, np.asarray(rewards), starts, tokens, cfg.horizon, cfg.gamma, cfg.plan.bank,
                        cfg.plan.succ_radius)
    timings["critic_s"] = round(time.perf_counter() - t0, 2)
    stats["critic"] = {"n_options": int(len(starts)), "terminal_options": int(tab["terminal"].sum())}
    log(f"critic tables: {stats['critic']} in {timings['critic_s']} s")
    tensors = {
        "encoder": {**art.prefixed("model", enc.state_dict()),
                    "norm.mean": torch.as_tensor(mean), "norm.std": torch.as_tensor(std)},
        "tokenizer": art.prefixed("model", tok.state_dict()),
        "critic": {"z": torch.as_tensor(z.astype(np.float32)),
                   **{k: torch.as_tensor(v) for k, v in tab.items()}},
        "frames": {k: torch.as_tensor(v) for k, v in frame_table(frames, starts).items()},
    }
    return {"tensors": tensors, "stats": stats, "timings": timings}
