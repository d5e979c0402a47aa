"""Small building blocks shared by the methods' models (pure torch, no I/O)."""
from __future__ import annotations

from typing import List

import torch.nn as nn


def mlp(d_in: int, d_hidden: int, d_out: int, n_layers: int = 3, act=nn.SiLU) -> nn.Sequential:
    """``n_layers`` linear layers (``n_layers - 1`` hidden ones of width ``d_hidden``, each followed by ``act``)."""
    layers: List[nn.Module] = []
    d = d_in
    for _ in range(n_layers - 1):
        layers += [nn.Linear(d, d_hidden), act()]
        d = d_hidden
    layers.append(nn.Linear(d, d_out))
    return nn.Sequential(*layers)
