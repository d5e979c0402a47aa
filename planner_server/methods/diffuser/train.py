"""Diffuser (Janner et al. 2022) and Diffuser_t: training, fine-tuning on an observation-only demo,
loading, and the open-loop planner.

Departures from the original, for 2 CPU cores (all in ``DiffuserConfig``): 64 diffusion steps for
training and sampling (the original Maze2D configs: 256); the U-Net sees the plan at a ``stride``
of 4 environment steps (a 256-step horizon is 64 knots) and the planner interpolates the knots
linearly back to every step for the tracking controller; a smaller U-Net (dim 32, mults 1-2-4).
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import time
import dataclasses
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np
import torch

from planner_server import artifacts as art
from planner_server.methods import kit
from planner_server.methods.base import BasePlanner, DemoContext, PlannerInfo, check_contexts, no_goals, seed_list
from planner_server.methods.diffuser.model import GaussianDiffusion, TemporalUnet
from shared.specs import WorldSpec


@dataclass
class DiffuserConfig:
    horizon: int = 256          # environment steps from the start state to the inpainted goal state
    stride: int = 8             # environment steps between two knots the U-Net sees
    dim: int = 32
    dim_mults: Tuple[int, ...] = (1, 2, 4)
    n_diffusion: int = 64
    steps: int = 10000
    batch: int = 32
    lr: float = 5e-4
    action_weight: float = 1.0  # loss weight of the action channels (1 = the original's uniform x0 loss)
    ema_decay: float = 0.999    # the planner samples with an exponential moving average of the weights
    ema_start: int = 500        # EMA = the weights until this step, then updated every step
    sample_steps: int = 0       # 0 = all n_diffusion steps at planning time
    # training speed: the dtype of the step's convolutions and matrix products (float32 | bfloat16 |
    # auto = bfloat16 where the CPU runs it fast; CPU autocast, the weights, Adam and the average
    # stay float32), torch's fused CPU Adam, and the learning rate over the run (constant | cosine:
    # from lr down to 0 at the last step)
    train_dtype: str = "float32"
    fused_adam: bool = False
    lr_schedule: str = "constant"
    # the tracking controller: keyword arguments of the world's tracker (JSON), sent as
    # info()["tracking"]; each world's preset gives Diffuser's controller in its tracker's terms
    tracking: str = "{}"
    # the state dims that are the time derivatives of the skill positions (one per skill dim, in
    # order): diffuser_t fills them from the demo's position differences; [] = not derivable, those
    # channels are left out of the fine-tuning loss like every other non-position channel
    velocity_dims: List[int] = dataclasses.field(default_factory=list)
    # diffuser_t: fine-tuning on the demo (observation channels only)
    finetune_steps: int = 600
    finetune_lr: float = 1e-4

    @classmethod
    def tiny(cls) -> "DiffuserConfig":
        return cls(horizon=16, stride=2, dim=8, dim_mults=(1, 2), n_diffusion=4, steps=4, batch=4, finetune_steps=3)

    @property
    def knots(self) -> int:
        return self.horizon // self.stride


def _config(args, world_preset=None) -> DiffuserConfig:
    cfg = kit.configure(DiffuserConfig, "diffuser", args, world_preset)
    cfg.dim_mults = tuple(int(m) for m in cfg.dim_mults)
    tracking_kwargs(cfg)
    _check_speed_fields(cfg)
    if cfg.horizon % cfg.stride:
        raise ValueError(f"horizon {cfg.horizon} must be a multiple of stride {cfg.stride}")
    return cfg


LR_SCHEDULES = ("constant", "cosine")


def _check_speed_fields(cfg: DiffuserConfig):
    """The training-speed fields: the autocast dtype (None = float32) after validating the schedule."""
    if cfg.lr_schedule not in LR_SCHEDULES:
        raise ValueError(f"diffuser.lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got {cfg.lr_schedule!r}")
    return kit.train_dtype(cfg.train_dtype, "diffuser.train_dtype")


def _scheduler(opt, cfg: DiffuserConfig, steps: int):
    """None (constant lr) or a cosine decay from lr to 0 over ``steps`` optimizer steps."""
    if cfg.lr_schedule == "constant":
        return None
    n = max(1, steps)
    return torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 0.5 * (1.0 + math.cos(math.pi * min(i, n) / n)))


def tracking_kwargs(cfg: DiffuserConfig) -> dict:
    try:
        kw = json.loads(cfg.tracking or "{}")
    except ValueError:
        kw = None
    if not isinstance(kw, dict):
        raise ValueError(f"diffuser.tracking must be a JSON object of tracker keyword arguments, got {cfg.tracking!r}")
    return kw


class Limits:
    """Per-dimension min-max to [-1, 1] (the original's LimitsNormalizer)."""

    def __init__(self, lo: torch.Tensor, hi: torch.Tensor):
        self.lo, self.hi = lo.float(), torch.maximum(hi.float(), lo.float() + 1e-6)

    def __call__(self, x):
        return (x - self.lo) / (self.hi - self.lo) * 2 - 1

    def inverse(self, x):
        return (x + 1) / 2 * (self.hi - self.lo) + self.lo

    def state_dict(self, p):
        return {f"{p}.lo": self.lo.contiguous(), f"{p}.hi": self.hi.contiguous()}

    @classmethod
    def from_state(cls, t, p):
        return cls(t[f"{p}.lo"], t[f"{p}.hi"])


def build(cfg: DiffuserConfig, spec: WorldSpec) -> GaussianDiffusion:
    net = TemporalUnet(cfg.knots, spec.action_dim + spec.state_dim, cfg.dim, cfg.dim_mults)
    return GaussianDiffusion(net, spec.action_dim, cfg.n_diffusion)


def _cond(x: torch.Tensor, a: int):
    return {0: x[:, 0, a:], x.shape[1] - 1: x[:, -1, a:]}


def train_diffuser(args, spec: WorldSpec, data, world_preset=None) -> dict:
    torch.manual_seed(args.seed)
    cfg = _config(args, world_preset)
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
        cfg_i, t_i, _ = kit.read_method_artifacts(init, "diffuser", ["diffuser"])
        steps = cfg.steps
        cfg = kit.with_overrides(kit.dataclass_from(DiffuserConfig, cfg_i["diffuser"]), "diffuser", args)
        cfg.dim_mults, cfg.steps = tuple(cfg.dim_mults), steps
        _check_speed_fields(cfg)
        lim = Limits.from_state(t_i["diffuser"], "norm.traj")
        steps_before = int(json.loads((Path(init) / "train_stats.json").read_text()).get("steps_total", cfg_i["diffuser"]["steps"]))
    model = build(cfg, spec)
    if init:
        model.net.load_state_dict(kit.sub(t_i["diffuser"], "model"))
    opt = kit.adam(model.parameters(), cfg.lr, cfg.fused_adam)
    sched = _scheduler(opt, cfg, cfg.steps)
    dtype = _check_speed_fields(cfg)
    ema = copy.deepcopy(model.net).requires_grad_(False)
    chan_w = torch.cat([torch.full((spec.action_dim,), float(cfg.action_weight)), torch.ones(spec.state_dim)])
    idx = torch.arange(0, cfg.horizon, cfg.stride)
    idx = torch.cat([idx[:-1], torch.tensor([cfg.horizon - 1])]) if cfg.stride > 1 else idx  # last knot = step H-1
    g = torch.Generator().manual_seed(args.seed)
    bar = kit.progress(cfg.steps, "diffuser", not args.quiet)
    losses = []
    for i in range(cfg.steps):
        t = starts[torch.randint(len(starts), (cfg.batch,), generator=g)]
        x0 = lim(traj[t[:, None] + idx[None]])
        with kit.autocast(dtype):
            loss = model.loss(x0, _cond(x0, spec.action_dim), weight=chan_w)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if sched is not None:
            sched.step()
        _ema_update(ema, model.net, cfg.ema_decay if i >= cfg.ema_start else 0.0)
        losses.append(loss.item())
        if i % 100 == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-100:]):.4f}")
        bar.update(1)
    bar.close()
    stats = {"final_loss": float(np.mean(losses[-100:])), "seconds": round(time.perf_counter() - t0, 1),
             "cpu_seconds": round(time.process_time() - c0, 1), "windows": int(len(starts)),
             "steps_total": steps_before + cfg.steps, "init": init,
             "loss_curve": [round(float(np.mean(losses[k:k + 500])), 5) for k in range(0, len(losses), 500)]}
    tensors = {"diffuser": {**kit.prefixed("model", ema.state_dict()), **lim.state_dict("norm.traj")}}
    kit.write_method_artifacts(args.out, "diffuser", spec, {"diffuser": asdict(cfg)}, tensors, stats, data.meta,
                               args.seed)
    return {"out": str(args.out), "method": "diffuser", **stats}


@torch.no_grad()
def _ema_update(ema: torch.nn.Module, net: torch.nn.Module, decay: float) -> None:
    e_p, n_p = list(ema.parameters()), [p.detach() for p in net.parameters()]
    torch._foreach_mul_(e_p, decay)
    torch._foreach_add_(e_p, n_p, alpha=1.0 - decay)
    for e, b in zip(ema.buffers(), net.buffers()):
        e.copy_(b)


def _velocity_scale(data, spec: WorldSpec, vel_dims: Sequence[int]) -> Optional[float]:
    """Least-squares c in vel_{t+1} ~ c * (pos_{t+1} - pos_t) over the source data (no actions):
    how a position-only demo gets the velocity channels ``vel_dims`` of its observations."""
    if not vel_dims:
        return None
    a, b = spec.skill_slice
    if len(vel_dims) != b - a:
        raise ValueError(f"diffuser.velocity_dims {list(vel_dims)}: one state dim per skill dim ({b - a}) is needed")
    v = np.flatnonzero(data.valid)
    dp = data.observations[v + 1, a:b] - data.observations[v, a:b]
    vel = data.observations[v + 1][:, list(vel_dims)]
    return float((vel * dp).sum() / max(1e-12, (dp * dp).sum()))


def demo_states(demo: np.ndarray, spec: WorldSpec, fill: np.ndarray, vel_dims: Sequence[int] = (),
                vel_scale: Optional[float] = None) -> np.ndarray:
    """(T, skill_dim) positions -> (T, state_dim) states: the positions, ``vel_dims`` from position
    differences (``vel_scale`` times), every other dim ``fill`` (the source data's mean)."""
    a, b = spec.skill_slice
    s = np.repeat(np.asarray(fill, dtype=np.float64)[None], len(demo), 0)
    s[:, a:b] = demo
    if vel_dims:
        d = np.diff(demo, axis=0, prepend=demo[:1])
        s[:, list(vel_dims)] = vel_scale * d
    return s


def finetune_on_demo(model, opt, lim, traj: torch.Tensor, idx: torch.Tensor, n_starts: int, a_dim: int,
                     weight: torch.Tensor, steps: int, batch: int, g: torch.Generator, label: str, show: bool,
                     dtype=None) -> list:
    """Diffuser_t's fine-tuning loop: ``steps`` batches of windows ``traj[start + idx]`` (normalized
    by ``lim``) of the demo's trajectory, whose first ``a_dim`` channels (the actions a demo does not
    have) are set to mid-range and weighted out of the loss by ``weight``; returns the losses."""
    bar = kit.progress(steps, label, show)
    losses = []
    for _ in range(steps):
        st = torch.randint(n_starts, (batch,), generator=g)
        x0 = lim(traj[st[:, None] + idx[None]])
        x0[..., :a_dim] = 0.0
        with kit.autocast(dtype):
            loss = model.loss(x0, _cond(x0, a_dim), weight=weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
        bar.update(1)
    bar.close()
    return losses


def train_diffuser_t(args, spec: WorldSpec, data, world_preset=None) -> dict:
    """Fine-tune a ``diffuser`` artifact (``--init``; trained here when not given) on one target
    observation-only demo (``--demo FILE``): every suffix of the demo, padded with its last point
    (zero velocity) to the horizon; the loss covers the channels the demo gives (positions, and the
    velocities ``diffuser.velocity_dims`` derived from them), never the actions."""
    torch.manual_seed(args.seed)
    cfg = _config(args, world_preset)
    demo_path = getattr(args, "demo", None)
    if not demo_path:
        raise ValueError("diffuser_t needs the target's observation-only demo: --demo FILE "
                         "(written by 'sim-client demo --env ENV --target T --out FILE')")
    demo = kit.read_demo(demo_path, spec)
    t0, c0 = time.perf_counter(), time.process_time()
    init = getattr(args, "init", None)
    if not init:
        init = str(args.out) + ".diffuser-init"
        train_diffuser(argparse.Namespace(**{**vars(args), "out": init}), spec, data, world_preset)
    cfg_i, t, _ = kit.read_method_artifacts(init, "diffuser", ["diffuser"])
    cfg = kit.with_overrides(kit.dataclass_from(DiffuserConfig, cfg_i["diffuser"]), "diffuser", args)
    cfg.dim_mults = tuple(cfg.dim_mults)
    model = build(cfg, spec)
    model.net.load_state_dict(kit.sub(t["diffuser"], "model"))
    lim = Limits.from_state(t["diffuser"], "norm.traj")
    vel_dims = [int(i) for i in cfg.velocity_dims]
    vs = _velocity_scale(data, spec, vel_dims)
    states = demo_states(demo, spec, data.observations.mean(0), vel_dims, vs)
    pad = np.repeat(states[-1:], cfg.horizon, 0)                  # the demo's end held: zero velocity
    pad[:, vel_dims] = 0.0
    full = torch.from_numpy(np.concatenate([states, pad])).float()
    a_dim = spec.action_dim
    traj = torch.cat([torch.zeros(len(full), a_dim), full], -1)      # no actions in the demo: masked out
    idx = torch.arange(0, cfg.horizon, cfg.stride)
    idx = torch.cat([idx[:-1], torch.tensor([cfg.horizon - 1])]) if cfg.stride > 1 else idx
    seen = torch.zeros(spec.state_dim)            # the channels the demo gives: positions (+ their velocities)
    seen[spec.skill_slice[0]:spec.skill_slice[1]] = 1.0
    seen[vel_dims] = 1.0
    weight = torch.cat([torch.zeros(a_dim), seen])
    opt = kit.adam(model.parameters(), cfg.finetune_lr, cfg.fused_adam)
    dtype = _check_speed_fields(cfg)
    g = torch.Generator().manual_seed(args.seed + 1)
    losses = finetune_on_demo(model, opt, lim, traj, idx, len(states), a_dim, weight, cfg.finetune_steps,
                              cfg.batch, g, "diffuser_t", not args.quiet, dtype)
    stats = {"final_loss": float(np.mean(losses[-100:])) if losses else None,
             "seconds": round(time.perf_counter() - t0, 1), "cpu_seconds": round(time.process_time() - c0, 1),
             "demo_points": int(len(demo)), "velocity_scale": vs}
    tensors = {"diffuser": {**kit.prefixed("model", model.net.state_dict()), **lim.state_dict("norm.traj")}}
    kit.write_method_artifacts(args.out, "diffuser_t", spec, {"diffuser": asdict(cfg)}, tensors, stats, data.meta,
                               args.seed, {"init": str(init), "demo": str(Path(demo_path).resolve()),
                                           "demo_sha256": art.sha256_file(Path(demo_path)),
                                           "target": getattr(args, "target", None)})
    return {"out": str(args.out), "method": "diffuser_t", **stats}


class DiffuserPlanner(BasePlanner):
    """Open-loop Diffuser planning behind the planner contract.

    ``plan`` samples one trajectory of ``horizon`` steps from the state to the task goal (start and
    goal inpainted; the goal state is the goal position at zero velocity), interpolated from the
    knots to every step: ``observations`` (horizon, S) and ``actions`` (horizon, A). The runner follows
    it with the world's tracker at Diffuser's gains (``info()["tracking"]``); the plan is padded to the
    episode length with its last state (zero velocity), so, as in the original, the agent holds the
    last planned state once the diffused horizon is over. No mask.
    """

    codebook_size = 1

    def __init__(self, spec: WorldSpec, cfg: DiffuserConfig, model: GaussianDiffusion, lim: Limits, method: str,
                 manifest_hash: str, manifest: dict, path: Optional[Path] = None):
        self.world_spec, self.cfg, self.model, self.lim = spec, cfg, model.eval(), lim
        # a plan covers the whole episode: the diffused horizon, then its last (goal) state held
        self.plan_len = max(cfg.horizon, spec.episode_len)
        self.spec = spec.__class__(**{**spec.__dict__, "horizon": self.plan_len})
        self.method, self.manifest_hash, self.manifest, self.path = method, manifest_hash, manifest, path
        a, b = spec.skill_slice
        goal = torch.zeros(spec.state_dim)
        goal[a:b] = torch.tensor(spec.goal, dtype=torch.float32)
        self.goal_n = lim(torch.cat([torch.zeros(spec.action_dim), goal]))[spec.action_dim:]
        idx = np.arange(0, cfg.horizon, cfg.stride)
        self.knot_t = np.concatenate([idx[:-1], [cfg.horizon - 1]]) if cfg.stride > 1 else idx
        self._rng = torch.Generator().manual_seed(0)

    def info(self) -> PlannerInfo:
        return kit.base_info(self.spec, self.method, self.manifest_hash, self.manifest, execution="track",
                             replan_every=self.plan_len, tracking=tracking_kwargs(self.cfg), n_candidates=1,
                             diffusion_horizon=self.cfg.horizon,
                             diffusion_steps=self.cfg.sample_steps or self.cfg.n_diffusion, stride=self.cfg.stride,
                             target=self.manifest.get("target"))

    def encode_demo(self, demo) -> DemoContext:
        return kit.mask_free(self.spec, demo)

    @torch.no_grad()
    def plan_batch(self, states, contexts, seeds=None, n_candidates: Optional[int] = None, goals=None,
                   candidates: bool = False) -> List[dict]:
        t0 = time.perf_counter()
        no_goals(goals, self.method)
        s = torch.as_tensor(np.asarray(states, dtype=np.float32)).reshape(-1, self.spec.state_dim)
        check_contexts(contexts, len(s), 1)
        a_dim = self.spec.action_dim
        seeds = seed_list(seeds, len(s))
        out = []
        for i in range(len(s)):
            g = torch.Generator().manual_seed(int(seeds[i])) if seeds[i] is not None else self._rng
            start_n = self.lim(torch.cat([torch.zeros(a_dim), s[i]]))[a_dim:]
            cond = {0: start_n[None], self.cfg.knots - 1: self.goal_n[None]}
            x = self.model.sample((1, self.cfg.knots, a_dim + self.spec.state_dim), cond, generator=g,
                                  n_steps=self.cfg.sample_steps or None)
            x = self.lim.inverse(x[0]).numpy()
            steps = np.arange(self.cfg.horizon)
            full = np.stack([np.interp(steps, self.knot_t, x[:, c]) for c in range(x.shape[1])], 1)
            if self.plan_len > self.cfg.horizon:       # hold the last planned state (zero velocity, no action)
                hold = full[-1:].copy()
                hold[:, :a_dim] = 0.0
                hold[:, [a_dim + int(i) for i in self.cfg.velocity_dims]] = 0.0
                full = np.concatenate([full, np.repeat(hold, self.plan_len - self.cfg.horizon, 0)])
            obs = full[:, a_dim:].astype(np.float32)
            obs[0] = s[i].numpy()
            out.append({"observations": obs, "actions": np.clip(full[:, :a_dim], -1, 1).astype(np.float32),
                        "token": 0, "q": 0.0, "n_feasible": 1, "fallback": None,
                        "diagnostics": {"rounds": 1, "n_sampled": 0, "batch_size": len(s)}})
        dt = (time.perf_counter() - t0) * 1000
        for o in out:
            o["diagnostics"]["plan_ms"] = dt
        return out


def load(path, method: str, plan_overrides: Optional[dict] = None) -> DiffuserPlanner:
    cfg_all, t, manifest = kit.read_method_artifacts(path, method, ["diffuser"])
    spec = WorldSpec.from_dict(cfg_all["spec"])
    cfg = kit.dataclass_from(DiffuserConfig, {**cfg_all["diffuser"], **(plan_overrides or {})})
    cfg.dim_mults = tuple(cfg.dim_mults)
    model = build(cfg, spec)
    try:
        model.net.load_state_dict(kit.sub(t["diffuser"], "model"))
    except RuntimeError as e:
        raise art.ArtifactError(f"{path}: weights do not match config.json ({str(e).splitlines()[0]})") from None
    return DiffuserPlanner(spec, cfg, model, Limits.from_state(t["diffuser"], "norm.traj"), method,
                           art.manifest_hash(Path(path)), manifest, Path(path))
