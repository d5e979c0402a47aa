"""Small building blocks shared by the methods' models (pure torch, no I/O)."""
from __future__ import annotations

from typing import List, Optional

import torch.nn as nn
import torch.nn.functional as F


def mlp(d_in: int, d_hidden: int, d_out: int, n_layers: int = 3, act=nn.SiLU) -> nn.Sequential:
    """``n_layers`` linear layers (``n_layers - 1`` hidden ones of width ``d_hidden``, each followed by ``act``)."""
    layers: List[nn.Module] = []
    d = d_in
    for _ in range(n_layers - 1):
        layers += [nn.Linear(d, d_hidden), act()]
        d = d_hidden
    layers.append(nn.Linear(d, d_out))
    return nn.Sequential(*layers)


def relu_mlp(inp: int, hidden: int, depth: int, out: int) -> nn.Sequential:
    """``depth`` hidden ReLU layers of width ``hidden`` (the baselines' networks)."""
    return mlp(inp, hidden, out, n_layers=depth + 1, act=nn.ReLU)


def weights_key(module) -> tuple:
    """A cheap fingerprint of ``module``'s parameters: each one's object, device, storage and version
    (so it changes when a parameter is replaced, moved, given new data or updated in place), for
    caches of what is derived from the weights. Reads the parameter slots of the submodules
    ``module`` had when first asked (walking ``parameters()`` per call costs tens of microseconds)."""
    slots = module.__dict__.get("_weight_slots")
    if slots is None:
        slots = module.__dict__["_weight_slots"] = [(m._parameters, n) for m in module.modules() for n in m._parameters]
    return tuple((id(p), p.device, p.data_ptr(), p._version) for d, n in slots if (p := d[n]) is not None)


def linear_stack(modules) -> Optional[list]:
    """An ``mlp``'s modules (or a run of them) as ``(activation, weight, bias)`` per linear layer, the
    activation (``F.silu``, ``F.relu`` or None) being the one just before it; None where a module is
    neither a Linear nor one of those activations. With :func:`run_linear_stack`: the same
    operations as calling the modules, without their per-call overhead (the planner's hot path)."""
    acts = {nn.SiLU: F.silu, nn.ReLU: F.relu}
    out, act = [], None
    for m in modules:
        if type(m) in acts and act is None:
            act = acts[type(m)]
        elif type(m) is nn.Linear:
            out.append((act, m.weight, m.bias))
            act = None
        else:
            return None
    return out if act is None else None


def run_linear_stack(layers: list, x):
    """``x`` through :func:`linear_stack`'s layers."""
    for act, w, b in layers:
        x = F.linear(x if act is None else act(x), w, b)
    return x


class Scripted:
    """``fn`` compiled by TorchScript on first use (once per process), else ``fn`` itself.

    For the planner's per-decision tensor code: TorchScript runs the same operations in the same
    order without Python's per-operation overhead (the numbers are the same; tested per use).
    torch 2.13 marks ``torch.jit.script`` deprecated; ``torch.compile`` took 58 s to compile the
    denoiser here and was no faster (docs/method.md, "Speed of one decision"). So the warning is
    silenced, and where scripting is gone or fails the Python function runs instead (logged once)."""

    def __init__(self, fn):
        self.fn, self._compiled = fn, None
        self.__doc__ = fn.__doc__

    def _compile(self):
        import warnings

        import torch

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                self._compiled = torch.jit.script(self.fn)
        except Exception as e:           # no TorchScript in this torch: the same function, run by Python
            import logging

            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            logging.getLogger(__name__).warning("TorchScript could not compile %s (%s); it runs in Python",
                                                self.fn.__name__, first)
            self._compiled = self.fn
        return self._compiled

    def _get(self):
        return self._compiled if self._compiled is not None else self._compile()

    def __call__(self, *args):
        return self._get()(*args)

    @property
    def scripted(self) -> bool:
        """Whether calls run compiled (compiling now if that was not tried yet)."""
        return self._get() is not self.fn
