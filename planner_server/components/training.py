"""Small training helpers every method uses: one progress bar, Adam, CPU autocast and the
training dtype setting, action-labelled target data, and the baselines' extra ``mstt-train`` flags."""
from __future__ import annotations

import contextlib

import numpy as np
import torch

from shared.specs import WorldSpec


def progress_bar(total: int, desc: str, enabled: bool, initial: int = 0, unit: str = "it"):
    """The one progress bar of training (tqdm on stderr, refreshed at most once a second)."""
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=not enabled, mininterval=1.0,
                dynamic_ncols=True)


def train_dtype(name: str, field: str):
    """A training config's ``train_dtype`` (``float32`` | ``bfloat16`` | ``auto``: bfloat16 where the CPU
    runs it fast, ``planner_server.devices.fast_bfloat16``) -> None (float32) or ``torch.bfloat16``.
    ``field`` names the config field in the error message."""
    from planner_server.devices import resolve_dtype

    if str(name) not in ("float32", "bfloat16", "auto"):        # the sampling-only int8 values neither
        raise ValueError(f"{field} must be float32, bfloat16 or auto, got {name!r}")
    return resolve_dtype(str(name), "cpu")


def autocast(dtype):
    """The training step's context: CPU autocast to ``dtype`` (matrix products and convolutions in
    bfloat16; the weights, gradients and optimizer state stay float32), or nothing for None."""
    return torch.autocast("cpu", dtype=dtype) if dtype is not None else contextlib.nullcontext()


def adam(params, lr: float, fused: bool = False) -> torch.optim.Adam:
    """Adam; ``fused`` = torch's single-kernel CPU Adam (the same update, rounded differently)."""
    return torch.optim.Adam(params, lr=lr, fused=True) if fused else torch.optim.Adam(params, lr=lr)


@torch.no_grad()
def ema_update(ema: torch.nn.Module, net: torch.nn.Module, decay: float) -> None:
    """``ema <- decay * ema + (1 - decay) * net`` over the parameters; buffers copied."""
    e_p, n_p = list(ema.parameters()), [p.detach() for p in net.parameters()]
    torch._foreach_mul_(e_p, decay)
    torch._foreach_add_(e_p, n_p, alpha=1.0 - decay)
    for e, b in zip(ema.buffers(), net.buffers()):
        e.copy_(b)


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


BASELINE_FLAGS = {
    "--target-data": "action-labelled target data (sim-client collect --expert); bc_ta and dara",
    "--init": "an artifact folder to start from (bc_ta: a bc folder; diffuser_t: a diffuser folder; "
              "diffuser: one to continue training)",
    "--target": "the target world this artifact is for (recorded in its manifest)",
    "--demo": "the target's observation-only demo file (sim-client demo); the demo-tuned methods",
    "--encoder": "reuse the frame encoder of this artifact folder instead of training one (diffuser_visual)",
}


def add_baseline_arguments(p, *names: str) -> None:
    """Add the named baseline flags (``BASELINE_FLAGS``) to ``mstt-train``'s parser, once each."""
    have = {a for act in p._actions for a in act.option_strings}
    for name in names:
        if name not in have:
            p.add_argument(name, help=BASELINE_FLAGS[name], default=None)
