"""Diffuser on frame latents (``diffuser_visual``) and its fine-tuning on the target's image demo
(``diffuser_t_visual``): training, loading and the planner.

A trajectory step is ``[a_t (one-hot, 3), z_t (the frame latent, d)]``; ``z`` is the output of
the pixel methods' frame encoder (``components/frames.py``), standardized by its mean/std over the source data, and each channel
is then min-max normalized to [-1, 1] as the original does (``components.unet.Limits``). The network
and the sampler are the state Diffuser's (``components/unet.py``: temporal U-Net, x0 prediction,
cosine schedule). Conditioning is inpainting in the latent channels:
the current frame at step 0 and the goal frame at step H-1, in training (the window's own first and
last latents) and at every denoising step. The goal at planning time is the demo's last frame
(kept in the demo's context, ``encode_demo``), so the planner needs the demo and uses no mask.

Plans are executed as they are drawn: the argmax of the action channels at every step, open loop
for the whole horizon (``plan.replan_every`` = 0) or for ``replan_every`` steps before a new plan
from the current frame (the goal stays at step H-1: a receding horizon).

Departures, for 2 CPU cores: a smaller U-Net (dim 32, mults 1-2-4), 64 diffusion steps (the
original's U-Maze config), a few thousand training steps (original: 2 million), latents of a
16-d CNN encoder instead of states.
"""
from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path
from typing import Tuple

import numpy as np
import torch

from planner_server import artifacts as art
from planner_server.components.config import resolve
from planner_server.components.demos import read_image_demo
from planner_server.components.frames import EncoderConfig, FrameEncoder, as_frames, encode_frames, train_encoder
from planner_server.components.unet import Limits, finetune_on_demo, fit_windows
from planner_server.methods.diffuser_visual.config import DiffuserVisualConfig, VisualDiffuserConfig
from planner_server.methods.diffuser_visual.model import build
from shared.specs import WorldSpec

COMPONENTS = ("encoder", "diffuser")


def encoder_from(path) -> Tuple[FrameEncoder, EncoderConfig, dict]:
    """The frame encoder of an artifact folder that has one (mstt_visual, id_visual, diffuser_visual)."""
    path = Path(path)
    manifest = art.verify(path, required=("encoder",))
    cfg = art.load_config(path)
    ec = cfg.get("encoder") or (cfg.get("config") or {}).get("encoder")
    if not isinstance(ec, dict):
        raise ValueError(f"{path}: config.json has no encoder section (method {cfg.get('method')!r})")
    ec = EncoderConfig.from_dict(ec)
    enc = art.load_weights(FrameEncoder(ec.latent_dim, ec.width), art.load_tensors(path, "encoder"), "model", path)
    return enc, ec, manifest


def _encoder(args, spec: WorldSpec, data, enc_cfg: EncoderConfig, seed: int):
    """(encoder, its config, stats, frames uint8): reused from ``--encoder DIR`` or trained here."""
    frames = as_frames(data.observations, spec.state_dim)
    src = getattr(args, "encoder", None)
    if src:
        enc, enc_cfg, mf = encoder_from(src)
        same = mf.get("dataset_sha256") == data.meta.get("content_sha256")
        if not same and not getattr(args, "quiet", False):
            print(f"diffuser_visual: note: the encoder of {src} was trained on another dataset "
                  f"({mf.get('dataset_sha256')}, this one {data.meta.get('content_sha256')})", file=sys.stderr)
        return enc, enc_cfg, {"from": str(Path(src).resolve()), "same_dataset": bool(same), "seconds": 0.0}, frames
    t0 = time.perf_counter()
    enc, st = train_encoder(frames, np.asarray(data.actions).argmax(1), data.valid, enc_cfg, seed,
                            progress=not getattr(args, "quiet", False))
    return enc, enc_cfg, {**st, "seconds": round(time.perf_counter() - t0, 1)}, frames


def train_diffuser_visual(args, spec: WorldSpec, data, world_preset=None) -> dict:
    if not spec.obs_shape or not spec.discrete_actions:
        raise ValueError(f"diffuser_visual needs an image world with discrete actions; {spec.name} is not one")
    seed = int(getattr(args, "seed", 0) or 0)
    torch.manual_seed(seed)
    full = resolve(DiffuserVisualConfig, args, world_preset)
    cfg, enc_cfg = full.diffuser, full.encoder
    t0 = time.perf_counter()
    enc, enc_cfg, enc_stats, frames = _encoder(args, spec, data, enc_cfg, seed)
    z_raw = encode_frames(enc, frames)
    mean, std = z_raw.mean(0), z_raw.std(0) + 1e-6
    z = torch.as_tensor((z_raw - mean) / std)
    A, H = spec.action_dim, cfg.horizon
    act = torch.as_tensor(np.asarray(data.actions, dtype=np.float32))
    traj = torch.cat([torch.cat([act, act[-1:]]), z], -1)        # (N+1, A+d): step t = [a_t, z_t]
    lim = Limits(traj.min(0).values, traj.max(0).values)
    starts = torch.as_tensor(data.window_starts(H)).long()
    if len(starts) < 1:
        raise ValueError(f"no window of {H} valid steps in the dataset")
    model = build(cfg, A, z.shape[1])
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    ema = copy.deepcopy(model.net).requires_grad_(False)
    chan_w = torch.cat([torch.full((A,), float(cfg.action_weight)), torch.ones(z.shape[1])])
    ar = torch.arange(H)
    g = torch.Generator().manual_seed(seed)
    t1 = time.perf_counter()
    losses = fit_windows(model, opt, lim, traj, ar, starts, A, chan_w, cfg.steps, cfg.batch, g, "diffuser_visual",
                         not getattr(args, "quiet", False), ema=ema, ema_decay=cfg.ema_decay, ema_start=cfg.ema_start)
    stats = {"final_loss": float(np.mean(losses[-100:])) if losses else None, "encoder": enc_stats,
             "diffusion_seconds": round(time.perf_counter() - t1, 1), "seconds": round(time.perf_counter() - t0, 1),
             "windows": int(len(starts)), "steps_total": cfg.steps}
    tensors = {"encoder": {**art.prefixed("model", enc.state_dict()), "norm.mean": torch.as_tensor(mean),
                           "norm.std": torch.as_tensor(std)},
               "diffuser": {**art.prefixed("model", ema.state_dict()), **lim.state_dict("norm.traj")}}
    art.write_method_artifacts(args.out, "diffuser_visual", spec, {"diffuser": cfg.to_dict(), "encoder": enc_cfg.to_dict()},
                               tensors, stats, data.meta, seed,
                               {"encoder_from": enc_stats.get("from")} if enc_stats.get("from") else None)
    return {"out": str(args.out), "method": "diffuser_visual", **stats}


def train_diffuser_t_visual(args, spec: WorldSpec, data, world_preset=None) -> dict:
    """Fine-tune a ``diffuser_visual`` folder (``--init``; trained here when not given) on the
    target's one observation-only image demo (``--demo``): every suffix of the demo's latents,
    padded with its last frame to the horizon; the loss covers the latent channels only (the demo
    has no actions: the action channels are set to the middle of their range and masked out)."""
    seed = int(getattr(args, "seed", 0) or 0)
    torch.manual_seed(seed)
    demo_path = getattr(args, "demo", None)
    if not demo_path:
        raise ValueError("diffuser_t_visual needs the target's observation-only image demo: --demo FILE "
                         "(written by 'sim-client demo --env visualnav --target Target --out demo.npy')")
    demo = read_image_demo(demo_path, spec.state_dim)
    t0 = time.perf_counter()
    init = getattr(args, "init", None)
    if not init:
        init = str(args.out) + ".diffuser-init"
        train_diffuser_visual(argparse.Namespace(**{**vars(args), "out": init}), spec, data, world_preset)
    cfg_i, t, _ = art.read_method_artifacts(init, "diffuser_visual", list(COMPONENTS))
    over = dict(getattr(args, "overrides", None) or {})
    if any(k.startswith("encoder.") for k in over):
        raise ValueError("diffuser_t_visual keeps the encoder of its --init folder: drop the encoder.* settings")
    cfg = VisualDiffuserConfig.from_dict(cfg_i["diffuser"]).with_overrides(over)
    enc_cfg = EncoderConfig.from_dict(cfg_i["encoder"])
    enc = art.load_weights(FrameEncoder(enc_cfg.latent_dim, enc_cfg.width), t["encoder"], "model", init)
    mean, std = t["encoder"]["norm.mean"].numpy(), t["encoder"]["norm.std"].numpy()
    A, H = spec.action_dim, cfg.horizon
    model = build(cfg, A, enc_cfg.latent_dim)
    model.net.load_state_dict(art.sub(t["diffuser"], "model"))
    lim = Limits.from_state(t["diffuser"], "norm.traj")
    zd = (encode_frames(enc, demo) - mean) / std
    full = torch.as_tensor(np.concatenate([zd, np.repeat(zd[-1:], H, 0)])).float()   # the demo's end held
    traj = torch.cat([torch.zeros(len(full), A), full], -1)
    weight = torch.cat([torch.zeros(A), torch.ones(enc_cfg.latent_dim)])
    opt = torch.optim.Adam(model.parameters(), lr=cfg.finetune_lr)
    g = torch.Generator().manual_seed(seed + 1)
    # no actions in the demo: its action channels are mid-range and out of the loss
    losses = finetune_on_demo(model, opt, lim, traj, torch.arange(H), len(zd), A, weight, cfg.finetune_steps,
                              cfg.batch, g, "diffuser_t_visual", not getattr(args, "quiet", False))
    stats = {"final_loss": float(np.mean(losses[-100:])) if losses else None,
             "seconds": round(time.perf_counter() - t0, 1), "demo_frames": int(len(demo))}
    tensors = {"encoder": dict(t["encoder"]),
               "diffuser": {**art.prefixed("model", model.net.state_dict()), **lim.state_dict("norm.traj")}}
    art.write_method_artifacts(args.out, "diffuser_t_visual", spec, {"diffuser": cfg.to_dict(), "encoder": enc_cfg.to_dict()},
                               tensors, stats, data.meta, seed,
                               {"init": str(init), "demo": str(Path(demo_path).resolve()),
                                "demo_sha256": art.sha256_file(Path(demo_path)) if Path(demo_path).is_file() else None,
                                "target": getattr(args, "target", None)})
    return {"out": str(args.out), "method": "diffuser_t_visual", **stats}
