"""The ID baseline's decision: where the agent is on the demo and the inverse model's action toward
the demo's next frame. Pure computation, no I/O."""
from __future__ import annotations

from typing import Optional, Tuple

import numpy as np
import torch

from planner_server.components.frames import FrameEncoder


def follow_demo(encoder: FrameEncoder, z: np.ndarray, demo_z: np.ndarray, lookahead: int, temperature: float,
                seed: Optional[int]) -> Tuple[int, int, np.ndarray, float]:
    """(demo index j nearest to ``z``, action id, target latent, the action's logit): the action the
    inverse head ``g(z, z_demo[j + lookahead])`` gives, its argmax or (``temperature`` > 0) a draw from
    its softmax by ``seed``."""
    j = int(np.argmin(((demo_z - z) ** 2).sum(1)))
    tgt = demo_z[min(j + lookahead, len(demo_z) - 1)]
    with torch.no_grad():
        logits = encoder.inverse(torch.as_tensor(np.concatenate([z, tgt])[None])).numpy()[0]
    if temperature > 0:
        w = np.exp((logits - logits.max()) / temperature)
        a = int(np.random.default_rng(seed).choice(len(w), p=w / w.sum()))
    else:
        a = int(np.argmax(logits))
    return j, a, tgt, float(logits[a])
