"""Diffuser (Janner et al. 2022) trained on the source data (``mstt-train --method diffuser``), and
Diffuser_t (``--method diffuser_t``): the same fine-tuned on the target's single observation-only
demonstration."""
from __future__ import annotations

import argparse
import copy
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from planner_server import artifacts as art
from planner_server.components.config import resolve
from planner_server.components.demos import read_demo
from planner_server.components.training import adam, train_dtype
from planner_server.components.unet import Limits, finetune_on_demo, fit_windows
from planner_server.methods.diffuser.config import DiffuserConfig
from planner_server.methods.diffuser.model import build, demo_states, knot_index, velocity_scale
from shared.specs import WorldSpec


def _scheduler(opt, cfg: DiffuserConfig, steps: int):
    """None (constant lr) or a cosine decay from lr to 0 over ``steps`` optimizer steps."""
    if cfg.lr_schedule == "constant":
        return None
    n = max(1, steps)
    return torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 0.5 * (1.0 + math.cos(math.pi * min(i, n) / n)))


def train_diffuser(args, spec: WorldSpec, data, world_preset=None) -> dict:
    torch.manual_seed(args.seed)
    cfg = resolve(DiffuserConfig, args, world_preset)
    t0, c0 = time.perf_counter(), time.process_time()
    obs = torch.from_numpy(data.observations).float()
    act = torch.from_numpy(data.actions).float()
    starts = torch.from_numpy(data.window_starts(cfg.horizon)).long()
    if len(starts) < 1:
        raise ValueError(f"no window of {cfg.horizon} valid steps in the dataset")
    traj = torch.cat([torch.cat([act, act[-1:]]), obs], -1)          # (N+1, A+S): step t = [a_t, s_t]
    lim = Limits(traj.min(0).values, traj.max(0).values)
    init, steps_before = getattr(args, "init", None), 0
    if init:            # continue training a diffuser artifact (its config; --set steps=N more steps)
        cfg_i, t_i, _ = art.read_method_artifacts(init, "diffuser", ["diffuser"])
        steps = cfg.steps
        cfg = DiffuserConfig.from_dict(cfg_i["diffuser"]).with_overrides(getattr(args, "overrides", None))
        cfg.steps = steps
        lim = Limits.from_state(t_i["diffuser"], "norm.traj")
        steps_before = int(json.loads((Path(init) / "train_stats.json").read_text()).get("steps_total", cfg_i["diffuser"]["steps"]))
    model = build(cfg, spec)
    if init:
        model.net.load_state_dict(art.sub(t_i["diffuser"], "model"))
    opt = adam(model.parameters(), cfg.lr, cfg.fused_adam)
    sched = _scheduler(opt, cfg, cfg.steps)
    dtype = train_dtype(cfg.train_dtype, "diffuser.train_dtype")
    ema = copy.deepcopy(model.net).requires_grad_(False)
    chan_w = torch.cat([torch.full((spec.action_dim,), float(cfg.action_weight)), torch.ones(spec.state_dim)])
    idx = knot_index(cfg)
    g = torch.Generator().manual_seed(args.seed)
    losses = fit_windows(model, opt, lim, traj, idx, starts, spec.action_dim, chan_w, cfg.steps, cfg.batch, g,
                         "diffuser", not args.quiet, dtype=dtype, sched=sched, ema=ema, ema_decay=cfg.ema_decay,
                         ema_start=cfg.ema_start)
    stats = {"final_loss": float(np.mean(losses[-100:])), "seconds": round(time.perf_counter() - t0, 1),
             "cpu_seconds": round(time.process_time() - c0, 1), "windows": int(len(starts)),
             "steps_total": steps_before + cfg.steps, "init": init,
             "loss_curve": [round(float(np.mean(losses[k:k + 500])), 5) for k in range(0, len(losses), 500)]}
    tensors = {"diffuser": {**art.prefixed("model", ema.state_dict()), **lim.state_dict("norm.traj")}}
    art.write_method_artifacts(args.out, "diffuser", spec, {"diffuser": cfg.to_dict()}, tensors, stats, data.meta,
                               args.seed)
    return {"out": str(args.out), "method": "diffuser", **stats}


def train_diffuser_t(args, spec: WorldSpec, data, world_preset=None) -> dict:
    """Fine-tune a ``diffuser`` artifact (``--init``; trained here when not given) on one target
    observation-only demo (``--demo FILE``): every suffix of the demo, padded with its last point
    (zero velocity) to the horizon; the loss covers the channels the demo gives (positions, and the
    velocities ``diffuser.velocity_dims`` derived from them), never the actions."""
    torch.manual_seed(args.seed)
    cfg = resolve(DiffuserConfig, args, world_preset)
    demo_path = getattr(args, "demo", None)
    if not demo_path:
        raise ValueError("diffuser_t needs the target's observation-only demo: --demo FILE "
                         "(written by 'sim-client demo --env ENV --target T --out FILE')")
    demo = read_demo(demo_path, spec)
    t0, c0 = time.perf_counter(), time.process_time()
    init = getattr(args, "init", None)
    if not init:
        init = str(args.out) + ".diffuser-init"
        train_diffuser(argparse.Namespace(**{**vars(args), "out": init}), spec, data, world_preset)
    cfg_i, t, _ = art.read_method_artifacts(init, "diffuser", ["diffuser"])
    cfg = DiffuserConfig.from_dict(cfg_i["diffuser"]).with_overrides(getattr(args, "overrides", None))
    model = build(cfg, spec)
    model.net.load_state_dict(art.sub(t["diffuser"], "model"))
    lim = Limits.from_state(t["diffuser"], "norm.traj")
    vel_dims = [int(i) for i in cfg.velocity_dims]
    vs = velocity_scale(data, spec, vel_dims)
    states = demo_states(demo, spec, data.observations.mean(0), vel_dims, vs)
    pad = np.repeat(states[-1:], cfg.horizon, 0)                  # the demo's end held: zero velocity
    pad[:, vel_dims] = 0.0
    full = torch.from_numpy(np.concatenate([states, pad])).float()
    a_dim = spec.action_dim
    traj = torch.cat([torch.zeros(len(full), a_dim), full], -1)      # no actions in the demo: masked out
    idx = knot_index(cfg)
    seen = torch.zeros(spec.state_dim)            # the channels the demo gives: positions (+ their velocities)
    seen[spec.skill_slice[0]:spec.skill_slice[1]] = 1.0
    seen[vel_dims] = 1.0
    weight = torch.cat([torch.zeros(a_dim), seen])
    opt = adam(model.parameters(), cfg.finetune_lr, cfg.fused_adam)
    dtype = train_dtype(cfg.train_dtype, "diffuser.train_dtype")
    g = torch.Generator().manual_seed(args.seed + 1)
    losses = finetune_on_demo(model, opt, lim, traj, idx, len(states), a_dim, weight, cfg.finetune_steps,
                              cfg.batch, g, "diffuser_t", not args.quiet, dtype)
    stats = {"final_loss": float(np.mean(losses[-100:])) if losses else None,
             "seconds": round(time.perf_counter() - t0, 1), "cpu_seconds": round(time.process_time() - c0, 1),
             "demo_points": int(len(demo)), "velocity_scale": vs}
    tensors = {"diffuser": {**art.prefixed("model", model.net.state_dict()), **lim.state_dict("norm.traj")}}
    art.write_method_artifacts(args.out, "diffuser_t", spec, {"diffuser": cfg.to_dict()}, tensors, stats, data.meta,
                               args.seed, {"init": str(init), "demo": str(Path(demo_path).resolve()),
                                           "demo_sha256": art.sha256_file(Path(demo_path)),
                                           "target": getattr(args, "target", None)})
    return {"out": str(args.out), "method": "diffuser_t", **stats}
