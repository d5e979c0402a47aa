"""What a method is: one ``Method`` entry, defined in ``planner_server/methods/<name>/`` and named in
the registry (``planner_server/methods/__init__.py``). The artifact folder's ``config.json`` carries
``"method"``; the loader dispatches on it (a folder without it is MSTT's).

The planner contract, which the Zenoh service and the in-process runner depend on and nothing else:

- ``info() -> dict``: at least ``env``, ``method``, ``needs_mask``, ``horizon``, ``state_dim``,
  ``action_dim``, ``skill_slice``, ``codebook_size``, ``manifest_hash``, ``execution``, ``replan_every``;
- ``infer_mask(demo (T, skill_dim)) -> (codebook_size,) bool``: what the demo admits. A method that
  uses no mask says ``needs_mask: False`` in ``info`` and returns an all-true mask (its
  ``codebook_size`` may be 1);
- ``plan_batch(states (B, state_dim), masks (B, L), seeds, n_candidates) -> [plan dict]`` and
  ``plan(state, mask, seed, n_candidates)``; a plan dict holds ``observations`` (H, state_dim),
  ``actions`` (H, action_dim), ``token``, ``q``, ``n_feasible``, ``fallback`` and ``diagnostics``.
- optional, per-demo state beside the mask: ``demo_guide(demo) -> object or None``. Where a planner
  has it and returns something, the service keeps it with the mask (its mask cache, keyed by
  ``mask_id``) and the in-process runner with its mask handle, and both pass it back as
  ``plan_batch(..., guides=[one per row])`` / ``plan(..., guide=)``; a planner without it is called
  as before. The wire protocol does not change (requests name the mask by ``mask_id`` or send the demo).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Optional


@dataclass(frozen=True)
class TrainRecipe:
    """What a sweep (``mstt-sweep``) gives ``mstt-train --method NAME`` besides the source data
    (``--data``) and the training seed: a method trained per target gets one folder per target
    (``--target T``) and may take the target's action-labelled expert data (``--target-data``),
    its built-in observation-only demo (``--demo FILE``), and the folder of another method of its
    package trained with the same seed (``--init``; that target's folder if it is per target too)."""
    per_target: bool = False
    target_data: bool = False
    demo: bool = False
    init: Optional[str] = None


@dataclass(frozen=True)
class Method:
    name: str
    train: Callable[..., Any]        # train(args: argparse.Namespace-like, spec, data) -> dict of timings/paths
    load: Callable[..., Any]         # load(path, plan_overrides: Optional[dict]) -> planner
    needs_mask: bool = True
    description: str = ""
    add_arguments: Optional[Callable[[Any], None]] = None   # extra mstt-train flags
    train_devices: tuple = ("cpu",)  # device types ``mstt-train --device`` may name for this method
    recipe: Optional[TrainRecipe] = None   # what a sweep trains it from (None: not swept)
