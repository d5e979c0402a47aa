"""Diffuser on frame latents (``diffuser_visual``) and its fine-tuning on the target's image demo
(``diffuser_t_visual``): training, loading and the planner.

A trajectory step is ``[a_t (one-hot, 3), z_t (the frame latent, d)]``; ``z`` is the output of
``mstt_visual``'s frame encoder, standardized by its mean/std over the source data, and each channel
is then min-max normalized to [-1, 1] as the original does (``diffuser.train.Limits``). The network
and the sampler are the state Diffuser's (``diffuser/model.py``: temporal U-Net, x0 prediction,
cosine schedule); its EMA update is reused too. Conditioning is inpainting in the latent channels:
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
import dataclasses
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np
import torch

from planner_server import artifacts as art
from planner_server.methods import kit
from planner_server.methods.base import BasePlanner, DemoContext, PlannerInfo, check_contexts, no_goals, seed_list
from planner_server.methods.diffuser.model import GaussianDiffusion, TemporalUnet
from planner_server.methods.diffuser.train import Limits, _cond, _ema_update, finetune_on_demo
from planner_server.methods.mstt_visual.models import FrameEncoder, encode_frames
from planner_server.methods.mstt_visual.train import EncoderConfig, train_encoder
from shared.specs import WorldSpec

COMPONENTS = ("encoder", "diffuser")
PLAN_FIELDS = ("sample_steps", "replan_every", "actions")
ACTION_SOURCES = ("channels", "inverse")


@dataclass
class VisualDiffuserConfig:
    horizon: int = 64           # steps from the current frame (step 0) to the goal frame (step H-1)
    dim: int = 32
    dim_mults: Tuple[int, ...] = (1, 2, 4)
    n_diffusion: int = 64
    steps: int = 6000
    batch: int = 32
    lr: float = 5e-4
    action_weight: float = 1.0  # loss weight of the action channels (1 = the original's uniform x0 loss)
    ema_decay: float = 0.999
    ema_start: int = 500
    sample_steps: int = 0       # 0 = all n_diffusion steps at planning time
    replan_every: int = 0       # 0 = execute the whole plan open loop, then plan again
    # which actions a plan executes: "channels" = the argmax of its action channels; "inverse" = the
    # frame encoder's inverse-dynamics head on consecutive planned latents (the plan's latents followed,
    # as the state Diffuser's tracker follows its planned states; the last step from the channels)
    actions: str = "channels"
    finetune_steps: int = 600   # diffuser_t_visual
    finetune_lr: float = 1e-4

    @classmethod
    def tiny(cls) -> "VisualDiffuserConfig":
        return cls(horizon=8, dim=8, dim_mults=(1, 2), n_diffusion=4, steps=4, batch=4, ema_start=0, finetune_steps=3)


def _split_overrides(args, world_preset) -> Tuple[dict, dict]:
    over = dict(world_preset or {})
    over.update(getattr(args, "overrides", None) or {})
    bad = sorted(k for k in over if k.partition(".")[0] not in ("diffuser", "encoder"))
    if bad:
        raise ValueError(f"unknown setting(s) {', '.join(bad)}: diffuser_visual takes diffuser.FIELD and encoder.FIELD")
    return ({k: v for k, v in over.items() if k.startswith("diffuser.")},
            {k: v for k, v in over.items() if k.startswith("encoder.")})


def _configs(args, world_preset=None) -> Tuple[VisualDiffuserConfig, EncoderConfig]:
    from shared.overrides import apply_overrides

    d_over, e_over = _split_overrides(args, world_preset)
    cfg = kit.configure(VisualDiffuserConfig, "diffuser", argparse.Namespace(tiny=getattr(args, "tiny", False),
                                                                            overrides=d_over))
    cfg.dim_mults = tuple(int(m) for m in cfg.dim_mults)
    enc = EncoderConfig()
    if getattr(args, "tiny", False):
        enc.steps, enc.batch = 10, 16
    e = apply_overrides({"encoder": asdict(enc)}, e_over, what="encoder config")["encoder"]
    return cfg, kit.dataclass_from(EncoderConfig, e)


def build(cfg: VisualDiffuserConfig, action_dim: int, latent_dim: int) -> GaussianDiffusion:
    net = TemporalUnet(cfg.horizon, action_dim + latent_dim, cfg.dim, cfg.dim_mults)
    return GaussianDiffusion(net, action_dim, cfg.n_diffusion)


def as_frames(a, state_dim: int) -> np.ndarray:
    """Pixels in any layout ((N, 12288), (N, 64, 64, 3), float or uint8) -> (N, state_dim) uint8."""
    a = np.asarray(a)
    if a.dtype != np.uint8:
        a = np.clip(np.rint(a), 0, 255).astype(np.uint8)
    a = a.reshape(len(a), -1)
    if a.shape[1] != state_dim:
        raise ValueError(f"frames must have {state_dim} pixels each, got {a.shape[1]}")
    return a


def encoder_from(path) -> Tuple[FrameEncoder, EncoderConfig, dict]:
    """The frame encoder of an artifact folder that has one (mstt_visual, id_visual, diffuser_visual)."""
    path = Path(path)
    manifest = art.verify(path, required=("encoder",))
    cfg = art.load_config(path)
    ec = cfg.get("encoder") or (cfg.get("config") or {}).get("encoder")
    if not isinstance(ec, dict):
        raise ValueError(f"{path}: config.json has no encoder section (method {cfg.get('method')!r})")
    ec = kit.dataclass_from(EncoderConfig, ec)
    enc = FrameEncoder(ec.latent_dim, ec.width)
    try:
        enc.load_state_dict(art.sub(art.load_tensors(path, "encoder"), "model"))
    except RuntimeError as e:
        raise art.ArtifactError(f"{path}: encoder weights do not match its config ({str(e).splitlines()[0]})") from None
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
    cfg, enc_cfg = _configs(args, world_preset)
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
    bar = kit.progress(cfg.steps, "diffuser_visual", not getattr(args, "quiet", False))
    losses = []
    for i in range(cfg.steps):
        t = starts[torch.randint(len(starts), (cfg.batch,), generator=g)]
        x0 = lim(traj[t[:, None] + ar])
        loss = model.loss(x0, _cond(x0, A), weight=chan_w)
        opt.zero_grad()
        loss.backward()
        opt.step()
        _ema_update(ema, model.net, cfg.ema_decay if i >= cfg.ema_start else 0.0)
        losses.append(loss.item())
        if i % 100 == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-100:]):.4f}")
        bar.update(1)
    bar.close()
    stats = {"final_loss": float(np.mean(losses[-100:])) if losses else None, "encoder": enc_stats,
             "diffusion_seconds": round(time.perf_counter() - t1, 1), "seconds": round(time.perf_counter() - t0, 1),
             "windows": int(len(starts)), "steps_total": cfg.steps}
    tensors = {"encoder": {**kit.prefixed("model", enc.state_dict()), "norm.mean": torch.as_tensor(mean),
                           "norm.std": torch.as_tensor(std)},
               "diffuser": {**kit.prefixed("model", ema.state_dict()), **lim.state_dict("norm.traj")}}
    kit.write_method_artifacts(args.out, "diffuser_visual", spec, {"diffuser": asdict(cfg), "encoder": asdict(enc_cfg)},
                               tensors, stats, data.meta, seed,
                               {"encoder_from": enc_stats.get("from")} if enc_stats.get("from") else None)
    return {"out": str(args.out), "method": "diffuser_visual", **stats}


def read_image_demo(path, state_dim: int) -> np.ndarray:
    """An image demo (``sim-client demo --env visualnav``): ``.npy`` (T, 64, 64, 3) uint8 (no pickle) or
    a folder of PNG frames in name order -> (T, state_dim) uint8. Read here so the planner side never
    imports the simulator package."""
    p = Path(path)
    if p.is_dir():
        from PIL import Image

        files = sorted(f for f in p.iterdir() if f.suffix.lower() == ".png")
        if not files:
            raise ValueError(f"{p}: no PNG frames in this folder")
        a = np.stack([np.asarray(Image.open(f).convert("RGB")) for f in files])
    elif p.suffix.lower() == ".npy" and p.is_file():
        a = np.load(p, allow_pickle=False)
    else:
        raise ValueError(f"{p}: an image demo is an existing .npy file or a folder of PNG frames")
    if a.dtype != np.uint8 or len(a) < 2:
        raise ValueError(f"{p}: an image demo is at least 2 uint8 frames, got {a.dtype} {a.shape}")
    return as_frames(a, state_dim)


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
    cfg_i, t, _ = kit.read_method_artifacts(init, "diffuser_visual", list(COMPONENTS))
    d_over, e_over = _split_overrides(args, None)
    if e_over:
        raise ValueError("diffuser_t_visual keeps the encoder of its --init folder: drop the encoder.* settings")
    cfg = kit.with_overrides(kit.dataclass_from(VisualDiffuserConfig, cfg_i["diffuser"]), "diffuser",
                             argparse.Namespace(overrides=d_over))
    cfg.dim_mults = tuple(cfg.dim_mults)
    enc_cfg = kit.dataclass_from(EncoderConfig, cfg_i["encoder"])
    enc = FrameEncoder(enc_cfg.latent_dim, enc_cfg.width)
    enc.load_state_dict(kit.sub(t["encoder"], "model"))
    mean, std = t["encoder"]["norm.mean"].numpy(), t["encoder"]["norm.std"].numpy()
    A, H = spec.action_dim, cfg.horizon
    model = build(cfg, A, enc_cfg.latent_dim)
    model.net.load_state_dict(kit.sub(t["diffuser"], "model"))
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
               "diffuser": {**kit.prefixed("model", model.net.state_dict()), **lim.state_dict("norm.traj")}}
    kit.write_method_artifacts(args.out, "diffuser_t_visual", spec, {"diffuser": asdict(cfg), "encoder": asdict(enc_cfg)},
                               tensors, stats, data.meta, seed,
                               {"init": str(init), "demo": str(Path(demo_path).resolve()),
                                "demo_sha256": art.sha256_file(Path(demo_path)) if Path(demo_path).is_file() else None,
                                "target": getattr(args, "target", None)})
    return {"out": str(args.out), "method": "diffuser_t_visual", **stats}


class VisualDiffuserPlanner(BasePlanner):
    """Diffuser over frame latents behind the planner contract (``methods/base.py``).

    No mask (``info().needs_mask`` False, ``codebook_size`` 1, the context's mask ``[True]``); the
    goal is the demo's last frame, whose latent the planner keeps in the demo's context
    (``encode_demo``) and gets back with every plan. A plan's ``observations`` are the planned
    **latents** (H, d) (``info()["option_obs_dim"]``), ``actions`` one-hot rows (H, 3): the argmax of
    the planned action channels at each step.
    """

    codebook_size = 1

    def __init__(self, spec: WorldSpec, cfg: VisualDiffuserConfig, encoder: FrameEncoder, mean: np.ndarray,
                 std: np.ndarray, model: GaussianDiffusion, lim: Limits, method: str, manifest_hash: str = "",
                 manifest: Optional[dict] = None, path: Optional[Path] = None):
        self.world_spec, self.cfg = spec, cfg
        self.spec = dataclasses.replace(spec, horizon=cfg.horizon)      # a plan is H steps
        self.encoder, self.model, self.lim = encoder.eval(), model.eval(), lim
        self.mean, self.std = mean.astype(np.float32), std.astype(np.float32)
        self.latent_dim = int(encoder.latent_dim)
        self.method, self.manifest_hash, self.manifest, self.path = method, manifest_hash, manifest or {}, path

    def info(self) -> PlannerInfo:
        return kit.base_info(self.spec, self.method, self.manifest_hash, self.manifest, execution="open_loop",
                             replan_every=int(self.cfg.replan_every or self.cfg.horizon), option_obs_dim=self.latent_dim,
                             n_candidates=1, option_obs="latent", discrete_actions=True,
                             goal="the demo's last frame (its latent), inpainted at the plan's last step",
                             diffusion_horizon=self.cfg.horizon, actions_from=self.cfg.actions,
                             diffusion_steps=self.cfg.sample_steps or self.cfg.n_diffusion,
                             target=self.manifest.get("target"))

    def latents(self, frames) -> np.ndarray:
        a = as_frames(frames, self.world_spec.state_dim)
        with torch.no_grad():
            z = self.encoder(torch.as_tensor(a)).numpy()
        return (z - self.mean) / self.std

    def _check_demo(self, demo) -> np.ndarray:
        d = np.asarray(demo)
        if d.ndim < 2 or len(d) < 1 or d[0].size != self.world_spec.state_dim:
            raise ValueError(f"demo must be (T, {self.world_spec.state_dim}) pixels (or (T, 64, 64, 3)), "
                             f"got {tuple(d.shape)}")
        return d

    def encode_demo(self, demo) -> DemoContext:
        """No mask; the context keeps the goal the plans are inpainted with: the latent of the demo's
        last frame, (d,) float32."""
        d = self._check_demo(demo)
        return DemoContext(mask=np.ones(1, dtype=bool), n_windows=0,
                           data=self.latents(d[-1:])[0].astype(np.float32))

    @torch.no_grad()
    def plan_batch(self, states, contexts, seeds=None, n_candidates: Optional[int] = None, goals=None,
                   candidates: bool = False) -> List[dict]:
        t0 = time.perf_counter()
        no_goals(goals, self.method)
        z = torch.as_tensor(self.latents(states))
        B, A, H = len(z), self.spec.action_dim, self.cfg.horizon
        guides = [c.data for c in check_contexts(contexts, B, 1)]
        seeds = seed_list(seeds, B)
        out = []
        for i in range(B):
            if guides[i] is None:
                raise ValueError(f"{self.method} plans toward the demo's last frame: give it the demo "
                                 "(in sim-client eval: a target, or --demo FILE for the source world)")
            goal = torch.as_tensor(np.asarray(guides[i], dtype=np.float32)).reshape(-1)
            if goal.shape[0] != self.latent_dim:
                raise ValueError(f"guide has {goal.shape[0]} dims, the latents {self.latent_dim}")
            g = torch.Generator().manual_seed(int(seeds[i]) if seeds[i] is not None else 0)
            start_n = self.lim(torch.cat([torch.zeros(A), z[i]]))[A:]
            goal_n = self.lim(torch.cat([torch.zeros(A), goal]))[A:]
            x = self.model.sample((1, H, A + self.latent_dim), {0: start_n[None], H - 1: goal_n[None]},
                                  generator=g, n_steps=self.cfg.sample_steps or None)
            x = self.lim.inverse(x[0]).numpy()
            ids = x[:, :A].argmax(1)
            if self.cfg.actions == "inverse":          # the actions that take each planned latent to the next
                raw = torch.as_tensor(x[:, A:] * self.std + self.mean)
                ids[:-1] = self.encoder.inverse(torch.cat([raw[:-1], raw[1:]], 1)).argmax(1).numpy()
            acts = np.zeros((H, A), np.float32)
            acts[np.arange(H), ids] = 1.0
            out.append({"observations": x[:, A:].astype(np.float32), "actions": acts, "token": 0, "q": 0.0,
                        "n_feasible": 1, "fallback": None,
                        "diagnostics": {"rounds": 1, "n_sampled": 0, "batch_size": B,
                                        "goal_distance": float(np.linalg.norm(x[-1, A:] - goal.numpy()))}})
        dt = (time.perf_counter() - t0) * 1000
        for o in out:
            o["diagnostics"]["plan_ms"] = dt
        return out


def load(path, method: str, plan_overrides: Optional[dict] = None) -> VisualDiffuserPlanner:
    cfg_all, t, manifest = kit.read_method_artifacts(path, method, list(COMPONENTS))
    over = dict(plan_overrides or {})
    bad = sorted(set(over) - set(PLAN_FIELDS))
    if bad:
        raise ValueError(f"unknown plan setting(s) for {method}: {', '.join(bad)} (known: {', '.join(PLAN_FIELDS)})")
    cfg = kit.dataclass_from(VisualDiffuserConfig, cfg_all["diffuser"])
    for k, v in over.items():
        setattr(cfg, k, str(v) if k == "actions" else int(v))
    if cfg.actions not in ACTION_SOURCES:
        raise ValueError(f"plan.actions must be one of {', '.join(ACTION_SOURCES)}, got {cfg.actions!r}")
    cfg.dim_mults = tuple(cfg.dim_mults)
    spec = WorldSpec.from_dict(cfg_all["spec"])
    enc_cfg = kit.dataclass_from(EncoderConfig, cfg_all["encoder"])
    enc = FrameEncoder(enc_cfg.latent_dim, enc_cfg.width)
    model = build(cfg, spec.action_dim, enc_cfg.latent_dim)
    try:
        enc.load_state_dict(kit.sub(t["encoder"], "model"))
        model.net.load_state_dict(kit.sub(t["diffuser"], "model"))
    except (RuntimeError, KeyError) as e:
        raise art.ArtifactError(f"{path}: weights do not match config.json ({str(e).splitlines()[0]})") from None
    return VisualDiffuserPlanner(spec, cfg, enc, t["encoder"]["norm.mean"].numpy(), t["encoder"]["norm.std"].numpy(),
                                 model, Limits.from_state(t["diffuser"], "norm.traj"), method,
                                 art.manifest_hash(Path(path)), manifest, Path(path))
