"""What the three trainers share: the dataset as window tensors, logging, checkpoints, progress."""
from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Optional

import torch
from safetensors.torch import load_file, save_file

from shared.dataset import OfflineData
from shared.specs import WorldSpec


@dataclass
class Windows:
    """Index view of a dataset: option t covers observations[t : t+H] and actions[t : t+H]."""

    obs: torch.Tensor        # (N+1, state_dim) float32, the contiguous stream
    act: torch.Tensor        # (N, action_dim)
    starts: torch.Tensor     # (M,) int64 window starts whose H steps are valid
    horizon: int
    spec: WorldSpec

    @classmethod
    def from_data(cls, data: OfflineData, spec: WorldSpec, horizon: int) -> "Windows":
        if data.observations.shape[1] != spec.state_dim:
            raise ValueError(f"dataset states have {data.observations.shape[1]} dims, the {spec.name} spec "
                             f"says {spec.state_dim}: wrong --env for this dataset?")
        starts = data.window_starts(horizon)
        if len(starts) < 16:
            raise ValueError(f"dataset too small: {len(starts)} windows of {horizon} steps")
        return cls(torch.from_numpy(data.observations).float(), torch.from_numpy(data.actions).float(),
                   torch.from_numpy(starts).long(), horizon, spec)

    def obs_windows(self, t: torch.Tensor, length: Optional[int] = None) -> torch.Tensor:
        idx = t[:, None] + torch.arange(length or self.horizon)
        return self.obs[idx]

    def act_windows(self, t: torch.Tensor) -> torch.Tensor:
        return self.act[t[:, None] + torch.arange(self.horizon)]

    def skill_windows(self, t: torch.Tensor) -> torch.Tensor:
        a, b = self.spec.skill_slice
        return self.obs_windows(t)[..., a:b]


class StepLogger:
    """Losses per step into a CSV file (one per component)."""

    def __init__(self, path: Optional[Path], fields):
        self.path = path
        self.fields = ["step", "time_s"] + list(fields)
        self.t0 = time.perf_counter()
        self._f = None
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            new = not path.exists()
            self._f = open(path, "a", newline="")
            self._w = csv.DictWriter(self._f, fieldnames=self.fields)
            if new:
                self._w.writeheader()

    def log(self, step: int, **values) -> None:
        if self._f is not None:
            row = {"step": step, "time_s": round(time.perf_counter() - self.t0, 3)}
            row.update({k: (round(float(v), 6) if v is not None else "") for k, v in values.items()})
            self._w.writerow(row)
            self._n = getattr(self, "_n", 0) + 1
            if self._n % 50 == 0:
                self._f.flush()

    def close(self):
        if self._f is not None:
            self._f.close()


class Checkpointer:
    """Resumable training state: model (+ optimizer) tensors in safetensors, step and RNG in JSON."""

    def __init__(self, folder: Optional[Path], name: str, every: int):
        self.folder, self.name, self.every = folder, name, every

    def _paths(self):
        return self.folder / f"{self.name}.ckpt.safetensors", self.folder / f"{self.name}.ckpt.json"

    def save(self, step: int, modules: Dict[str, torch.nn.Module], optim: torch.optim.Optimizer) -> None:
        if self.folder is None:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        tensors = {}
        for mname, m in modules.items():
            for k, v in m.state_dict().items():
                tensors[f"model/{mname}/{k}"] = v.detach().clone().contiguous()
        osd = optim.state_dict()
        for pid, st in osd["state"].items():
            for k, v in st.items():
                if torch.is_tensor(v):
                    tensors[f"optim/{pid}/{k}"] = v.detach().clone().contiguous().reshape(v.shape)
        st_path, js_path = self._paths()
        save_file(tensors, str(st_path) + ".tmp")
        Path(str(st_path) + ".tmp").replace(st_path)
        js_path.write_text(json.dumps({"step": step, "param_groups": osd["param_groups"],
                                       "torch_rng": torch.get_rng_state().tolist()}))

    def maybe_save(self, step, modules, optim):
        if self.folder is not None and self.every > 0 and step % self.every == 0:
            self.save(step, modules, optim)

    def load(self, modules: Dict[str, torch.nn.Module], optim: torch.optim.Optimizer) -> int:
        if self.folder is None:
            return 0
        st_path, js_path = self._paths()
        if not (st_path.is_file() and js_path.is_file()):
            return 0
        tensors = load_file(str(st_path))
        meta = json.loads(js_path.read_text())
        for mname, m in modules.items():
            pre = f"model/{mname}/"
            m.load_state_dict({k[len(pre):]: v for k, v in tensors.items() if k.startswith(pre)})
        state = {}
        for k, v in tensors.items():
            if k.startswith("optim/"):
                _, pid, key = k.split("/", 2)
                state.setdefault(int(pid), {})[key] = v
        optim.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
        torch.set_rng_state(torch.tensor(meta["torch_rng"], dtype=torch.uint8))
        return int(meta["step"])


def progress(total: int, desc: str, enabled: bool, initial: int = 0):
    from planner_server.components.training import progress_bar

    return progress_bar(total, desc, enabled, initial)
