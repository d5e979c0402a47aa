"""What the baseline methods share: artifact I/O for one-policy folders, a reactive planner that
answers the planner contract with one action per call, MLPs, and small training helpers.

Nothing here names a world or a method; each method folder (``bc/``, ``diffuser/``, ``dara/``)
builds on it. Shapes: states (B, state_dim), goals (B, skill_dim), actions (B, action_dim) in [-1, 1].
"""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np
import torch
from torch import nn

from planner_server import artifacts as art
from planner_server.artifacts import prefixed, sub  # noqa: F401  (the baselines' tensor layout)
from planner_server.methods.base import BasePlanner, DemoContext, PlannerInfo, check_contexts, no_goals
from shared.specs import WorldSpec


def mlp(inp: int, hidden: int, depth: int, out: int) -> nn.Sequential:
    """``depth`` hidden ReLU layers of width ``hidden`` (planner_server.nn.mlp with the baselines' sizes)."""
    from planner_server.nn import mlp as _mlp

    return _mlp(inp, hidden, out, n_layers=depth + 1, act=nn.ReLU)


def mask_free(spec: WorldSpec, demo, data=None) -> DemoContext:
    """``encode_demo`` of a planner that uses no mask: the demo's shape is checked, the mask is one
    true bit, ``data`` whatever the planner keeps of the demo."""
    demo = np.asarray(demo, dtype=np.float64)
    if demo.ndim != 2 or demo.shape[1] != spec.skill_dim:
        raise ValueError(f"demo must be (T, {spec.skill_dim}), got {tuple(demo.shape)}")
    return DemoContext(mask=np.ones(1, dtype=bool), n_windows=0, data=data)


NO_DEMO = DemoContext(mask=np.ones(1, dtype=bool))     # the context of a mask-free planner run without a demo


def dataclass_from(cls, d: dict):
    """Build a config dataclass from a dict, refusing unknown fields with a clear message."""
    names = {f.name for f in dataclasses.fields(cls)}
    bad = sorted(set(d) - names)
    if bad:
        raise ValueError(f"unknown {cls.__name__} field(s): {', '.join(bad)}; known: {', '.join(sorted(names))}")
    return cls(**d)


def configure(cls, section: str, args, world_preset: Optional[dict] = None):
    """The method's config: ``cls()`` (``cls.tiny()`` with ``--tiny``), then the world's preset for the
    method, then ``--set SECTION.FIELD=VALUE`` (``args.overrides``); unknown fields are an error."""
    from shared.overrides import apply_overrides

    cfg = cls.tiny() if getattr(args, "tiny", False) else cls()
    over = dict(world_preset or {})
    over.update(getattr(args, "overrides", None) or {})
    d = apply_overrides({section: dataclasses.asdict(cfg)}, over, what=f"{section} config")[section]
    return dataclass_from(cls, d)


def with_overrides(cfg, section: str, args):
    """An existing config (e.g. read from an ``--init`` folder) with ``--set`` applied."""
    from shared.overrides import apply_overrides

    d = apply_overrides({section: dataclasses.asdict(cfg)}, getattr(args, "overrides", None) or {},
                        what=f"{section} config")[section]
    return dataclass_from(type(cfg), d)


def write_method_artifacts(out, method: str, spec: WorldSpec, config: dict, tensors: Dict[str, Dict[str, torch.Tensor]],
                           stats: dict, data_meta: dict, seed: int, extra_manifest: Optional[dict] = None) -> Path:
    cfg = {"method": method, "spec": spec.to_dict(), **config}
    mf = {"seed": seed, "env": spec.name, "method": method, "dataset_id": data_meta.get("dataset_id"),
          "dataset_sha256": data_meta.get("content_sha256"), **(extra_manifest or {})}
    return art.write_artifacts(Path(out), cfg, tensors, extra_json={"train_stats": stats}, manifest_extra=mf)


def read_method_artifacts(path, method: str, components: Sequence[str]):
    """Verify a folder and check it holds ``method``; returns (config, {component: tensors}, manifest)."""
    path = Path(path)
    manifest = art.verify(path, required=tuple(components))
    cfg = art.load_config(path)
    if cfg.get("method") != method:
        raise art.ArtifactError(f"{path}: config.json says method {cfg.get('method')!r}, not {method!r}")
    return cfg, {c: art.load_tensors(path, c) for c in components}, manifest


def base_info(spec: WorldSpec, method: str, manifest_hash: str, manifest: dict, execution: str = "open_loop",
              replan_every: Optional[int] = None, option_obs_dim: Optional[int] = None, tracking=None,
              **extra) -> PlannerInfo:
    """The ``PlannerInfo`` of a mask-free baseline (codebook size 1)."""
    return PlannerInfo(spec=spec, method=method, manifest_hash=manifest_hash, codebook_size=1, needs_mask=False,
                       execution=execution, replan_every=replan_every, option_obs_dim=option_obs_dim,
                       tracking=tracking, extra={"dataset_id": manifest.get("dataset_id"),
                                                 "code_version": manifest.get("code_version"), **extra})


class ReactivePlanner(BasePlanner):
    """A state-feedback policy behind the planner contract: each call returns one action.

    ``spec`` is the world's spec with ``horizon = 1`` (a plan is one step), so the service's shape
    checks and the runner (which executes ``len(plan["actions"])`` steps) need nothing special.
    ``policy(states (B, S)) -> actions (B, A)`` in [-1, 1]. There is no mask: ``encode_demo`` returns
    an all-true mask of size 1 and ``info().needs_mask`` is False.
    """

    codebook_size = 1

    def __init__(self, spec: WorldSpec, method: str, policy: Callable[[torch.Tensor], torch.Tensor],
                 manifest_hash: str = "", manifest: Optional[dict] = None, path: Optional[Path] = None,
                 info_extra: Optional[dict] = None):
        self.world_spec = spec
        self.spec = dataclasses.replace(spec, horizon=1)
        self.method, self.policy = method, policy
        self.manifest_hash, self.manifest, self.path = manifest_hash, manifest or {}, path
        self.info_extra = info_extra or {}

    def info(self) -> PlannerInfo:
        return base_info(self.spec, self.method, self.manifest_hash, self.manifest, execution="open_loop",
                         replan_every=1, **self.info_extra)

    def encode_demo(self, demo) -> DemoContext:
        return mask_free(self.spec, demo)

    @torch.no_grad()
    def plan_batch(self, states, contexts, seeds=None, n_candidates: Optional[int] = None, goals=None,
                   candidates: bool = False) -> List[dict]:
        t0 = time.perf_counter()
        no_goals(goals, self.method)
        s = torch.as_tensor(np.asarray(states, dtype=np.float32)).reshape(-1, self.spec.state_dim)
        check_contexts(contexts, len(s), 1)
        a = self.policy(s).clamp(-1.0, 1.0).numpy().astype(np.float32)
        dt = (time.perf_counter() - t0) * 1000
        sn = s.numpy()
        return [{"observations": sn[i:i + 1].copy(), "actions": a[i:i + 1].copy(), "token": 0, "q": 0.0,
                 "n_feasible": 1, "fallback": None,
                 "diagnostics": {"rounds": 1, "n_sampled": 0, "batch_size": len(sn), "plan_ms": dt}}
                for i in range(len(sn))]


def load_target_data(path, spec: WorldSpec):
    """Action-labelled target data (``sim-client collect --expert``), checked against the spec."""
    from shared.dataset import load_offline

    if not path:
        raise ValueError("this method needs action-labelled target data: pass --target-data DIR "
                         "(made by 'sim-client collect --expert --env ENV --variant TARGET --out DIR')")
    data = load_offline(path)
    if data.observations.shape[1] != spec.state_dim:
        raise ValueError(f"{path}: states have {data.observations.shape[1]} dims, {spec.name} has {spec.state_dim}")
    return data


def valid_steps(data) -> np.ndarray:
    return np.flatnonzero(data.valid)


def progress(total: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, mininterval=1.0, dynamic_ncols=True)


def read_demo(path, spec: WorldSpec) -> np.ndarray:
    """An observation-only demo file (``sim-client demo``: text rows, .json or .npy) -> (T, skill_dim).
    The planner side reads it itself so it never imports the simulator package."""
    import re

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such demo file")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        arr = np.load(path, allow_pickle=False)
    elif suffix == ".json":
        arr = json.loads(path.read_text())
    else:
        arr = [[float(v) for v in re.split(r"[,\s;]+", line.split("#", 1)[0].strip()) if v]
               for line in path.read_text().splitlines() if line.split("#", 1)[0].strip()]
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != spec.skill_dim or not np.isfinite(arr).all() or len(arr) < 2:
        raise ValueError(f"{path}: a demo is (T >= 2, {spec.skill_dim}) finite numbers, got {arr.shape}")
    return arr


def train_dtype(name: str, field: str):
    """A training config's ``train_dtype`` (``float32`` | ``bfloat16`` | ``auto``: bfloat16 where the CPU
    runs it fast, ``planner_server.devices.fast_bfloat16``) -> None (float32) or ``torch.bfloat16``.
    ``field`` names the config field in the error message."""
    from planner_server.devices import DeviceError, resolve_dtype

    try:
        return resolve_dtype(str(name), "cpu")
    except DeviceError:
        raise ValueError(f"{field} must be float32, bfloat16 or auto, got {name!r}") from None


def autocast(dtype):
    """The training step's context: CPU autocast to ``dtype`` (matrix products and convolutions in
    bfloat16; the weights, gradients and optimizer state stay float32), or nothing for None."""
    import contextlib

    return torch.autocast("cpu", dtype=dtype) if dtype is not None else contextlib.nullcontext()


def adam(params, lr: float, fused: bool) -> torch.optim.Adam:
    """Adam; ``fused`` = torch's single-kernel CPU Adam (the same update, rounded differently)."""
    return torch.optim.Adam(params, lr=lr, fused=True) if fused else torch.optim.Adam(params, lr=lr)
