"""Goal-conditioned behaviour cloning.

The policy is ``a = tanh(MLP(norm(s), norm(g)))`` trained by mean squared error. The source data's
controller drove toward goals it does not record, so goals are relabelled in hindsight: for a step
``t`` the goal is the skill part of a state reached ``k`` steps later in the same contiguous stretch,
``k`` uniform in ``[1, goal_horizon]``. At test time the goal is the task's goal (``spec.goal``).
``bc_ta`` starts from a ``bc`` artifact (``--init``) and fine-tunes on target demonstrations with the
same relabelling (the demonstrations end at the task goal and stay there).
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from planner_server.methods import kit
from planner_server.normalize import Normalizer
from shared.specs import WorldSpec


@dataclass
class BCConfig:
    hidden: int = 256
    depth: int = 3
    steps: int = 10000
    batch: int = 256
    lr: float = 1e-3
    goal_horizon: int = 256       # hindsight goals up to this many steps ahead
    relative_goal: bool = True    # also feed goal - position (the sanity row needs it, see docs/baselines.md)
    finetune_steps: int = 3000    # bc_ta: steps on the target data
    finetune_lr: float = 3e-4

    @classmethod
    def tiny(cls) -> "BCConfig":
        return cls(hidden=32, depth=2, steps=60, batch=64, goal_horizon=32, finetune_steps=30)


class GoalPolicy(torch.nn.Module):
    """Input: the normalized state, the normalized goal and (with ``relative_goal``) the goal minus
    the state's skill part, in the goal normalizer's units."""

    def __init__(self, spec: WorldSpec, cfg: BCConfig):
        super().__init__()
        self.relative = cfg.relative_goal
        self.skill = spec.skill_slice
        extra = spec.skill_dim if cfg.relative_goal else 0
        self.net = kit.mlp(spec.state_dim + spec.skill_dim + extra, cfg.hidden, cfg.depth, spec.action_dim)

    def forward(self, s_n: torch.Tensor, g_n: torch.Tensor, rel: torch.Tensor = None) -> torch.Tensor:
        parts = [s_n, g_n] + ([rel] if self.relative else [])
        return torch.tanh(self.net(torch.cat(parts, -1)))


def run_ends(valid: np.ndarray) -> np.ndarray:
    """For each step t, the observation index that ends its contiguous valid stretch."""
    n = len(valid)
    end = np.empty(n, dtype=np.int64)
    nxt = n
    for t in range(n - 1, -1, -1):
        if not valid[t]:
            nxt = t
        end[t] = nxt
    return end


class GoalSampler:
    """Hindsight goals: (t, goal index) pairs from a dataset's valid steps."""

    def __init__(self, data, horizon: int, seed: int):
        self.obs = torch.from_numpy(data.observations).float()
        self.act = torch.from_numpy(data.actions).float()
        self.steps = np.flatnonzero(data.valid)
        if len(self.steps) == 0:
            raise ValueError("the dataset holds no valid steps")
        self.end = run_ends(data.valid)
        self.horizon = horizon
        self.rng = np.random.default_rng(seed)

    def batch(self, n: int):
        t = self.steps[self.rng.integers(len(self.steps), size=n)]
        room = self.end[t] - t                  # obs indices t+1 .. end[t] exist in this stretch
        k = 1 + (self.rng.random(n) * np.minimum(room, self.horizon)).astype(np.int64)
        return torch.from_numpy(t), torch.from_numpy(t + k)


def _fit(policy, sampler, s_norm, g_norm, spec, steps, batch, lr, desc, show):
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    a, b = spec.skill_slice
    bar = kit.progress(steps, desc, show)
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


def train_bc(args, spec: WorldSpec, data, world_preset=None) -> dict:
    torch.manual_seed(args.seed)
    cfg = kit.configure(BCConfig, "bc", args, world_preset)
    t0, c0 = time.perf_counter(), time.process_time()
    obs = torch.from_numpy(data.observations).float()
    s_norm = Normalizer.fit(obs)
    a, b = spec.skill_slice
    g_norm = Normalizer.fit(obs[:, a:b])
    policy = GoalPolicy(spec, cfg)
    sampler = GoalSampler(data, cfg.goal_horizon, args.seed)
    loss = _fit(policy, sampler, s_norm, g_norm, spec, cfg.steps, cfg.batch, cfg.lr, "bc", not args.quiet)
    secs = round(time.perf_counter() - t0, 1)
    tensors = {"policy": {**kit.prefixed("model", policy.state_dict()), **s_norm.state_dict("norm.state"),
                          **g_norm.state_dict("norm.goal")}}
    stats = {"final_loss": loss, "seconds": secs, "cpu_seconds": round(time.process_time() - c0, 1), "source_steps": int(data.n_steps)}
    kit.write_method_artifacts(args.out, "bc", spec, {"bc": asdict(cfg)}, tensors, stats, data.meta, args.seed)
    return {"out": str(args.out), "method": "bc", **stats}


def train_bc_ta(args, spec: WorldSpec, data, world_preset=None) -> dict:
    """Fine-tune a ``bc`` artifact (``--init DIR``; trained here from ``--data`` when not given) on
    the target data (``--target-data DIR``)."""
    torch.manual_seed(args.seed)
    cfg = kit.configure(BCConfig, "bc", args, world_preset)
    target = kit.load_target_data(getattr(args, "target_data", None), spec)
    t0, c0 = time.perf_counter(), time.process_time()
    init = getattr(args, "init", None)
    if init:
        cfg_init, t, _ = kit.read_method_artifacts(init, "bc", ["policy"])
        cfg = kit.with_overrides(kit.dataclass_from(BCConfig, cfg_init["bc"]), "bc", args)
        pt = t["policy"]
    else:
        import argparse

        tmp = Path(str(args.out) + ".bc-init")
        train_bc(argparse.Namespace(**{**vars(args), "out": tmp}), spec, data, world_preset)
        _, t, _ = kit.read_method_artifacts(tmp, "bc", ["policy"])
        pt = t["policy"]
        init = str(tmp)
    policy = GoalPolicy(spec, cfg)
    policy.load_state_dict(kit.sub(pt, "model"))
    s_norm, g_norm = Normalizer.from_state(pt, "norm.state"), Normalizer.from_state(pt, "norm.goal")
    sampler = GoalSampler(target, cfg.goal_horizon, args.seed + 1)
    loss = _fit(policy, sampler, s_norm, g_norm, spec, cfg.finetune_steps, cfg.batch, cfg.finetune_lr, "bc_ta",
                not args.quiet)
    secs = round(time.perf_counter() - t0, 1)
    tensors = {"policy": {**kit.prefixed("model", policy.state_dict()), **s_norm.state_dict("norm.state"),
                          **g_norm.state_dict("norm.goal")}}
    stats = {"final_loss": loss, "seconds": secs, "cpu_seconds": round(time.process_time() - c0, 1), "target_steps": int(target.n_steps),
             "target_dataset": target.meta.get("dataset_id"), "target_variant": target.meta.get("variant")}
    kit.write_method_artifacts(args.out, "bc_ta", spec, {"bc": asdict(cfg)}, tensors, stats, data.meta, args.seed,
                               {"init": str(init), "target_dataset_id": target.meta.get("dataset_id"),
                                "target_dataset_sha256": target.meta.get("content_sha256"),
                                "target": target.meta.get("variant")})
    return {"out": str(args.out), "method": "bc_ta", **stats}


def load(path, method: str):
    cfg, t, manifest = kit.read_method_artifacts(path, method, ["policy"])
    from planner_server import artifacts as art

    spec = WorldSpec.from_dict(cfg["spec"])
    bcfg = kit.dataclass_from(BCConfig, cfg["bc"])
    pt = t["policy"]
    policy = GoalPolicy(spec, bcfg)
    try:
        policy.load_state_dict(kit.sub(pt, "model"))
    except RuntimeError as e:
        raise art.ArtifactError(f"{path}: weights do not match config.json ({str(e).splitlines()[0]})") from None
    policy.eval()
    s_norm, g_norm = Normalizer.from_state(pt, "norm.state"), Normalizer.from_state(pt, "norm.goal")
    goal_raw = torch.tensor(spec.goal, dtype=torch.float32)[None]
    goal = g_norm(goal_raw)
    a, b = spec.skill_slice

    def act(states: torch.Tensor) -> torch.Tensor:
        return policy(s_norm(states), goal.expand(len(states), -1), (goal_raw - states[:, a:b]) / g_norm.std)

    return kit.ReactivePlanner(spec, method, act, manifest_hash=art.manifest_hash(Path(path)), manifest=manifest,
                               path=Path(path), info_extra={"target": manifest.get("target")})


def add_arguments(p) -> None:
    """Flags of the baselines that mstt-train adds when a method asks for them (shared by bc/dara)."""
    names = {a for act in p._actions for a in act.option_strings}
    if "--target-data" not in names:
        p.add_argument("--target-data", help="action-labelled target data (sim-client collect --expert)")
    if "--init" not in names:
        p.add_argument("--init", help="an artifact folder to fine-tune from (bc_ta: a bc folder; diffuser_t: diffuser)")
    if "--target" not in names:
        p.add_argument("--target", help="the target world this artifact is for (recorded in its manifest)")
    if "--demo" not in names:
        p.add_argument("--demo", help="diffuser_t: the target's observation-only demo file (sim-client demo)")
