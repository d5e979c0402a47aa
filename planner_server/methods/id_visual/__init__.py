"""ID baseline of Table 3: an inverse-dynamics model fitted on the source data, following the demo
frames by nearest-frame matching (Radosavovic et al., 2021, as the paper uses it).

Training: the same CNN frame encoder as ``mstt_visual`` (reconstruction + inverse dynamics), whose
inverse head ``g(z_t, z_{t+1}) -> action`` is the model. ``config.py``, ``model.py`` (the decision),
``train.py``, ``planner.py``. Planning, at every step: the demo frame
nearest to the current one (latent distance) is where the agent is on the demo; the action is
``g(z_now, z_demo[j + lookahead])``.

It uses no mask: the demo's frame latents travel in the demo's context (``encode_demo``), which the
service caches by the demo's content hash, so every request is answered from its own demo.
"""
from __future__ import annotations

from planner_server.methods.base import Method


def _train(args, spec, data, world_preset=None):
    from planner_server.methods.id_visual.train import train

    return train(args, spec, data, world_preset)


def _load(path, plan_overrides=None, device: str = "cpu"):
    from planner_server.methods.id_visual.planner import load

    return load(path, plan_overrides)


def _config(args, spec, world_preset=None) -> dict:
    from planner_server.components.config import resolve
    from planner_server.methods.id_visual.config import IDConfig

    return resolve(IDConfig, args, world_preset).to_dict()


METHOD = Method(name="id_visual", train=_train, load=_load, needs_mask=False, config=_config,
                description="inverse dynamics on source data, following demo frames by nearest-frame matching")
