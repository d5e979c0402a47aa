"""BC's training (``mstt-train --method bc``) and BC_ta's fine-tuning on action-labelled target
demonstrations (``--method bc_ta``): the policy regresses the data's actions (mean squared error)
toward hindsight goals (``model.py``)."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from planner_server import artifacts as art
from planner_server.components.config import resolve
from planner_server.components.normalize import Normalizer
from planner_server.components.training import load_target_data, progress_bar
from planner_server.methods.bc.config import BCConfig
from planner_server.methods.bc.model import GoalPolicy, GoalSampler
from shared.specs import WorldSpec


def _fit(policy, sampler, s_norm, g_norm, spec, steps, batch, lr, desc, show):
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    a, b = spec.skill_slice
    bar = progress_bar(steps, desc, show)
    losses = []
    for i in range(steps):
        t, tg = sampler.batch(batch)
        s, gl = sampler.obs[t], sampler.obs[tg, a:b]
        pred = policy(s_norm(s), g_norm(gl), (gl - s[:, a:b]) / g_norm.std)
        loss = ((pred - sampler.act[t]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
        if i % 200 == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-200:]):.4f}")
        bar.update(1)
    bar.close()
    return float(np.mean(losses[-200:])) if losses else float("nan")


def _tensors(policy, s_norm, g_norm) -> dict:
    return {"policy": {**art.prefixed("model", policy.state_dict()), **s_norm.state_dict("norm.state"),
                       **g_norm.state_dict("norm.goal")}}


def train_bc(args, spec: WorldSpec, data, world_preset=None) -> dict:
    torch.manual_seed(args.seed)
    cfg = resolve(BCConfig, args, world_preset)
    t0, c0 = time.perf_counter(), time.process_time()
    obs = torch.from_numpy(data.observations).float()
    s_norm = Normalizer.fit(obs)
    a, b = spec.skill_slice
    g_norm = Normalizer.fit(obs[:, a:b])
    policy = GoalPolicy(spec, cfg)
    sampler = GoalSampler(data, cfg.goal_horizon, args.seed)
    loss = _fit(policy, sampler, s_norm, g_norm, spec, cfg.steps, cfg.batch, cfg.lr, "bc", not args.quiet)
    secs = round(time.perf_counter() - t0, 1)
    stats = {"final_loss": loss, "seconds": secs, "cpu_seconds": round(time.process_time() - c0, 1),
             "source_steps": int(data.n_steps)}
    art.write_method_artifacts(args.out, "bc", spec, {"bc": cfg.to_dict()}, _tensors(policy, s_norm, g_norm),
                               stats, data.meta, args.seed)
    return {"out": str(args.out), "method": "bc", **stats}


def train_bc_ta(args, spec: WorldSpec, data, world_preset=None) -> dict:
    """Fine-tune a ``bc`` artifact (``--init DIR``; trained here from ``--data`` when not given) on
    the target data (``--target-data DIR``) with the same relabelling (the demonstrations end at the
    task goal and stay there)."""
    torch.manual_seed(args.seed)
    cfg = resolve(BCConfig, args, world_preset)
    target = load_target_data(getattr(args, "target_data", None), spec)
    t0, c0 = time.perf_counter(), time.process_time()
    init = getattr(args, "init", None)
    if init:
        cfg_init, t, _ = art.read_method_artifacts(init, "bc", ["policy"])
        cfg = BCConfig.from_dict(cfg_init["bc"]).with_overrides(getattr(args, "overrides", None))
        pt = t["policy"]
    else:
        tmp = Path(str(args.out) + ".bc-init")
        train_bc(argparse.Namespace(**{**vars(args), "out": tmp}), spec, data, world_preset)
        _, t, _ = art.read_method_artifacts(tmp, "bc", ["policy"])
        pt = t["policy"]
        init = str(tmp)
    policy = GoalPolicy(spec, cfg)
    policy.load_state_dict(art.sub(pt, "model"))
    s_norm, g_norm = Normalizer.from_state(pt, "norm.state"), Normalizer.from_state(pt, "norm.goal")
    sampler = GoalSampler(target, cfg.goal_horizon, args.seed + 1)
    loss = _fit(policy, sampler, s_norm, g_norm, spec, cfg.finetune_steps, cfg.batch, cfg.finetune_lr, "bc_ta",
                not args.quiet)
    secs = round(time.perf_counter() - t0, 1)
    stats = {"final_loss": loss, "seconds": secs, "cpu_seconds": round(time.process_time() - c0, 1),
             "target_steps": int(target.n_steps), "target_dataset": target.meta.get("dataset_id"),
             "target_variant": target.meta.get("variant")}
    art.write_method_artifacts(args.out, "bc_ta", spec, {"bc": cfg.to_dict()}, _tensors(policy, s_norm, g_norm),
                               stats, data.meta, args.seed,
                               {"init": str(init), "target_dataset_id": target.meta.get("dataset_id"),
                                "target_dataset_sha256": target.meta.get("content_sha256"),
                                "target": target.meta.get("variant")})
    return {"out": str(args.out), "method": "bc_ta", **stats}
