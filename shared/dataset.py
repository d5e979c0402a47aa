"""The offline dataset as both sides see it: one call loads a Minari dataset folder into arrays.

Kept in ``shared`` so the planner (training) and the sim side (plots) read data the same way;
``minari`` is imported lazily, so importing this module needs numpy only.

Shapes: ``observations`` (N+1, state_dim) — the contiguous stream of full states (an image world's
frames, stored in Minari as the env gives them, e.g. (64, 64, 3), flattened row-major); ``actions``
(N, action_dim); ``valid`` (N,) bool — step t is usable (``observations[t+1]`` follows from
``observations[t]`` and ``actions[t]``); ``rewards`` (N,).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

DATASET_META = "mstt_dataset.json"


class DatasetError(ValueError):
    pass


@dataclass
class OfflineData:
    observations: np.ndarray
    actions: np.ndarray
    valid: np.ndarray
    meta: dict = field(default_factory=dict)
    rewards: Optional[np.ndarray] = None      # (N,) the stream's rewards (a dead step's is 0)

    @property
    def n_steps(self) -> int:
        return len(self.actions)

    def window_starts(self, horizon: int) -> np.ndarray:
        """Indices t such that steps t..t+H-1 are all valid (so observations t..t+H exist and chain)."""
        ok = self.valid.astype(np.int64)
        c = np.concatenate([[0], np.cumsum(ok)])
        t = np.arange(0, self.n_steps - horizon + 1)
        return t[(c[t + horizon] - c[t]) == horizon]


def read_meta(path) -> dict:
    """A dataset folder's ``mstt_dataset.json`` (its world, spec, presets, content hash)."""
    path = Path(path)
    meta_file = path / DATASET_META
    if not meta_file.is_file():
        raise DatasetError(f"{path}: not an MSTT dataset folder (missing {DATASET_META}); "
                           f"create one with 'sim-client collect --out {path}'")
    return json.loads(meta_file.read_text())


def load_offline(path) -> OfflineData:
    """Load a dataset folder written by ``sim-client collect``; clear errors for anything missing."""
    path = Path(path)
    meta = read_meta(path)
    import minari

    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        ds = minari.load_dataset(meta["dataset_id"])
        obs_parts, act_parts, valid_parts, rew_parts = [], [], [], []
        prev_last = None
        for ep in ds.iterate_episodes():
            o = ep.observations["observation"] if isinstance(ep.observations, dict) else ep.observations
            o = np.asarray(o, dtype=np.float32)
            o = o.reshape(len(o), -1)           # an image world's frames, flattened row-major (state_dim)
            a = np.asarray(ep.actions, dtype=np.float32)
            if prev_last is not None and not np.allclose(prev_last, o[0]):
                # not contiguous with the previous episode: keep its last observation as a dead step
                obs_parts.append(prev_last[None])
                act_parts.append(np.zeros((1, a.shape[1]), np.float32))
                valid_parts.append(np.zeros(1, bool))
                rew_parts.append(np.zeros(1, np.float64))
            obs_parts.append(o[:-1])
            act_parts.append(a)
            valid_parts.append(np.ones(len(a), bool))
            rew_parts.append(np.asarray(ep.rewards, np.float64))
            prev_last = o[-1]
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old
    if prev_last is None:
        raise DatasetError(f"{path}: the dataset holds no episodes")
    observations = np.concatenate(obs_parts + [prev_last[None]])
    return OfflineData(observations=observations, actions=np.concatenate(act_parts),
                       valid=np.concatenate(valid_parts), meta=meta, rewards=np.concatenate(rew_parts))
