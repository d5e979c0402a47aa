"""Training and planning of the ID baseline (see the package docstring)."""
from __future__ import annotations

import time
from pathlib import Path
from typing import List, Optional, Sequence

import numpy as np
import torch

from planner_server import artifacts as art
from planner_server.methods.base import BasePlanner, DemoContext, PlannerInfo, check_contexts, no_goals, seed_list
from planner_server.methods.mstt_visual.models import FrameEncoder
from planner_server.methods.mstt_visual.train import EncoderConfig, train_encoder
from shared.specs import WorldSpec

METHOD_NAME = "id_visual"
COMPONENTS = ("encoder",)


def train(args, spec, data, world_preset=None) -> dict:
    from shared.overrides import parse_overrides

    torch.set_num_threads(max(1, int(getattr(args, "threads", 1) or 1)))
    enc_cfg = EncoderConfig()
    if getattr(args, "tiny", False):
        enc_cfg.steps, enc_cfg.batch = 60, 32
    over = dict(world_preset or {})
    over.update(getattr(args, "overrides", None) or parse_overrides(getattr(args, "set", None)))
    plan = {"lookahead": 1,          # the next demo frame (the model is fitted on consecutive frames)
            "temperature": 0.0}      # 0: the inverse model's argmax; > 0: sample its softmax (by the request seed)
    for key, val in over.items():
        part, _, name = key.partition(".")
        if part == "encoder" and hasattr(enc_cfg, name):
            setattr(enc_cfg, name, type(getattr(enc_cfg, name))(val))
        elif part == "plan" and name in plan:
            plan[name] = type(plan[name])(val)
        else:
            raise ValueError(f"unknown setting {key!r} for {METHOD_NAME} (encoder.* or plan.lookahead)")
    seed = int(getattr(args, "seed", 0) or 0)
    t0 = time.perf_counter()
    frames = np.ascontiguousarray(data.observations, dtype=np.uint8)
    enc, stats = train_encoder(frames, np.asarray(data.actions).argmax(1), data.valid, enc_cfg, seed,
                               progress=not getattr(args, "quiet", False))
    secs = round(time.perf_counter() - t0, 2)
    config = {"method": METHOD_NAME, "spec": spec.to_dict(), "encoder": vars(enc_cfg), "plan": plan,
              "stats": {"encoder": stats}, "timings": {"encoder_s": secs}}
    path = art.write_artifacts(Path(args.out), config, {"encoder": {f"model.{k}": v for k, v in enc.state_dict().items()}},
                               manifest_extra={"dataset_id": data.meta.get("dataset_id"), "seed": seed,
                                               "method": METHOD_NAME})
    return {"out": str(path), "timings": {"encoder_s": secs}, "stats": stats}


class IDPlanner(BasePlanner):
    """Follows the demo's frames: no mask (codebook size 1); the demo's latents travel in its
    context, so every request is answered from its own demo."""

    def __init__(self, spec: WorldSpec, enc: FrameEncoder, lookahead: int, manifest_hash: str = "",
                 manifest: Optional[dict] = None, temperature: float = 0.0):
        self.spec, self.encoder, self.lookahead = spec, enc.eval(), int(lookahead)
        self.temperature = float(temperature)
        self.manifest_hash, self.manifest = manifest_hash, manifest or {}

    def info(self) -> PlannerInfo:
        return PlannerInfo(spec=self.spec, method=METHOD_NAME, manifest_hash=self.manifest_hash, codebook_size=1,
                           needs_mask=False, needs_demo=True, execution="open_loop", replan_every=1,
                           option_obs_dim=int(self.encoder.latent_dim),
                           extra={"option_obs": "latent", "lookahead": self.lookahead,
                                  "temperature": self.temperature, "dataset_id": self.manifest.get("dataset_id")})

    def _z(self, frames) -> np.ndarray:
        a = np.asarray(frames)
        if a.dtype != np.uint8:
            a = np.clip(np.rint(a), 0, 255).astype(np.uint8)
        with torch.no_grad():
            return self.encoder(torch.as_tensor(a.reshape(len(a), -1))).numpy()

    def encode_demo(self, demo) -> DemoContext:
        a = np.asarray(demo)
        if a.ndim < 2 or len(a) < 2 or a[0].size != self.spec.state_dim:
            raise ValueError(f"demo must be (T >= 2, {self.spec.state_dim}) pixels (or (T, 64, 64, 3)), "
                             f"got {tuple(a.shape)}")
        return DemoContext(mask=np.ones(1, bool), n_windows=len(a), data=self._z(a))

    def plan_batch(self, states, contexts, seeds: Optional[Sequence] = None, n_candidates: Optional[int] = None,
                   goals=None, candidates: bool = False) -> List[dict]:
        no_goals(goals, METHOD_NAME)
        z = self._z(states)
        contexts = check_contexts(contexts, len(z), 1)
        H = self.spec.horizon
        outs = []
        seeds = seed_list(seeds, len(z))
        for b in range(len(z)):
            dz = contexts[b].data
            if dz is None:
                raise ValueError("id_visual follows the demo's frames: give it the demo")
            j = int(np.argmin(((dz - z[b]) ** 2).sum(1)))
            tgt = dz[min(j + self.lookahead, len(dz) - 1)]
            with torch.no_grad():
                logits = self.encoder.inverse(torch.as_tensor(np.concatenate([z[b], tgt])[None])).numpy()[0]
            if self.temperature > 0:
                w = np.exp((logits - logits.max()) / self.temperature)
                a = int(np.random.default_rng(seeds[b]).choice(len(w), p=w / w.sum()))
            else:
                a = int(np.argmax(logits))
            acts = np.zeros((H, self.spec.action_dim), np.float32)
            acts[:, a] = 1.0
            outs.append({"observations": np.repeat(tgt[None].astype(np.float32), H, 0), "actions": acts,
                         "token": j, "q": float(logits[a]), "n_feasible": 1, "fallback": None,
                         "diagnostics": {"demo_index": j}})
        return outs


def load(path, plan_overrides: Optional[dict] = None) -> IDPlanner:
    from planner_server.methods.kit import read_method_artifacts

    path = Path(path)
    cfg, tensors, manifest = read_method_artifacts(path, METHOD_NAME, COMPONENTS)
    ec = EncoderConfig(**cfg["encoder"])
    enc = FrameEncoder(ec.latent_dim, ec.width)
    enc.load_state_dict(art.sub(tensors["encoder"], "model"))
    over = dict(plan_overrides or {})
    unknown = set(over) - {"lookahead", "temperature"}
    if unknown:
        raise ValueError(f"unknown plan setting(s) for {METHOD_NAME}: {', '.join(sorted(unknown))} (lookahead, temperature)")
    look = int(over.get("lookahead", cfg["plan"]["lookahead"]))
    temp = float(over.get("temperature", cfg["plan"].get("temperature", 0.0)))
    return IDPlanner(WorldSpec.from_dict(cfg["spec"]), enc, look, manifest_hash=art.manifest_hash(path), manifest=manifest,
                     temperature=temp)
