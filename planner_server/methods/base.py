"""The contract between a method and everything that serves it.

A **method** is one ``Method`` entry (training, loading, flags), defined in
``planner_server/methods/<name>/__init__.py`` and named in the registry
(``planner_server/methods/__init__.py``) or by an installed plug-in (entry-point group
``mstt.methods``). A **planner** is what ``Method.load`` returns: a :class:`BasePlanner`. The Zenoh
service (``planner_server/service.py``), the in-process runner (``sim_client/evaluate.py``) and the
benchmarks call these methods and nothing else::

    info()                    -> PlannerInfo     what it serves (spec, codebook, manifest hash, execution)
    encode_demo(demo)         -> DemoContext     everything it keeps of one demo (opaque beyond .mask)
    plan_batch(states, contexts, seeds, n_candidates, goals=None, candidates=False) -> [plan dict]
    plan(state, context, ...) -> plan dict       (written here, once)
    warmup()                                     (written here: a no-op unless a planner overrides it)
    token_paths(context)      -> (F, H, d) | None  the admitted tokens' paths, to draw (here: None)

The service caches contexts by the demo's content hash (``shared.protocol.mask_id_for``) and hands
each request's context back to ``plan_batch``; two demos never share a context. A goal (for a
planner whose ``info().takes_goal``) travels beside the context, one per row.

A plan dict holds ``observations`` (H, obs_dim) with H = ``info().spec.horizon`` and obs_dim =
``info().option_obs_dim or spec.state_dim``, ``actions`` (H, action_dim), ``token`` (int), ``q``
(float), ``n_feasible`` (int), ``fallback`` (None, or why no feasible candidate was found) and
``diagnostics`` (a JSON-able dict). With ``candidates=True`` it also holds ``candidates``: the
options the decision ranked, as ``{"observations": (n, H, obs_dim) float32, "tokens": (n,) int64,
"feasible": (n,) bool, "q": (n,) float32 (NaN where not scored), "chosen": int}``.
"""
from __future__ import annotations

import abc
import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable, List, Mapping, Optional, Sequence

import numpy as np

from shared.specs import WorldSpec

EXECUTIONS = ("open_loop", "track")


@dataclass(frozen=True)
class PlannerInfo:
    """What a planner serves; the service sends it (``to_dict``) as the ``planner`` part of ``info``.

    ``spec`` is the spec the planner plans in: the world's, with ``horizon`` = the length of one plan
    (1 for a reactive policy, the episode for an open-loop Diffuser plan). ``replan_every``: steps of
    a plan executed before the next decision (None = all of it). ``option_obs_dim``: the width of a
    plan's ``observations`` when they are not states (frame latents of an image world).
    ``tracking``: keyword arguments for the world's tracker (``execution="track"``). ``needs_demo``:
    the planner cannot plan without a demo even though it uses no mask (it follows the demo's frames).
    ``extra``: anything else the method reports (JSON-able, shown to clients as is)."""

    spec: WorldSpec
    method: str
    manifest_hash: str
    codebook_size: int = 1
    needs_mask: bool = True
    needs_demo: Optional[bool] = None       # None = needs_mask (a planner may need the demo without a mask)
    takes_goal: bool = False
    execution: str = "open_loop"
    replan_every: Optional[int] = None
    option_obs_dim: Optional[int] = None
    tracking: Optional[Mapping[str, Any]] = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.execution not in EXECUTIONS:
            raise ValueError(f"PlannerInfo.execution must be one of {EXECUTIONS}, got {self.execution!r}")
        if int(self.codebook_size) < 1:
            raise ValueError("PlannerInfo.codebook_size must be >= 1")

    @property
    def wants_demo(self) -> bool:
        return bool(self.needs_mask if self.needs_demo is None else self.needs_demo)

    @property
    def obs_dim(self) -> int:
        return int(self.option_obs_dim or self.spec.state_dim)

    def to_dict(self) -> dict:
        s = self.spec
        out = {"env": s.name, "method": self.method, "needs_mask": bool(self.needs_mask),
               "needs_demo": self.wants_demo, "takes_goal": bool(self.takes_goal), "horizon": int(s.horizon), "state_dim": int(s.state_dim),
               "action_dim": int(s.action_dim), "skill_slice": [int(v) for v in s.skill_slice],
               "codebook_size": int(self.codebook_size), "manifest_hash": str(self.manifest_hash),
               "execution": self.execution, "replan_every": self.replan_every}
        if self.option_obs_dim is not None:
            out["option_obs_dim"] = int(self.option_obs_dim)
        if self.tracking is not None:
            out["tracking"] = dict(self.tracking)
        for k, v in self.extra.items():
            out.setdefault(str(k), v)
        return out


@dataclass(frozen=True)
class DemoContext:
    """What a planner keeps of one demo. ``mask`` (codebook_size,) bool is what the demo admits
    (all true, size 1, for a planner without masks); ``n_windows`` how many windows it read;
    ``data``: anything else the planner needs at every decision (a guide polyline, the demo's frame
    latents, a default goal). Only the planner reads ``data``; the service only stores the context."""

    mask: np.ndarray
    n_windows: int = 0
    data: Any = None

    @property
    def n_feasible(self) -> int:
        return int(np.count_nonzero(self.mask))


class BasePlanner(abc.ABC):
    """The planner contract (see the module docstring). Subclasses implement ``info``,
    ``encode_demo`` and ``plan_batch``; ``plan`` and ``warmup`` are written here."""

    @abc.abstractmethod
    def info(self) -> PlannerInfo:
        """What this planner serves."""

    @abc.abstractmethod
    def encode_demo(self, demo) -> DemoContext:
        """Everything the planner keeps of ``demo`` ((T, skill_dim) positions, or (T, ...) frames).
        A demo the planner cannot use raises ``ValueError`` with a one-line reason."""

    @abc.abstractmethod
    def plan_batch(self, states, contexts: Sequence[DemoContext], seeds: Optional[Sequence[Optional[int]]] = None,
                   n_candidates: Optional[int] = None, goals: Optional[Sequence[Optional[np.ndarray]]] = None,
                   candidates: bool = False) -> List[dict]:
        """One plan dict per row of ``states`` (B, state_dim); row i uses ``contexts[i]``, ``seeds[i]``
        and (a planner that takes goals) ``goals[i]``. A row's answer must not depend on the batch."""

    # ------------------------------------------------------------------ written once
    def plan(self, state, context: DemoContext, seed: Optional[int] = None, n_candidates: Optional[int] = None,
             goal=None, candidates: bool = False) -> dict:
        """One decision at ``state`` (state_dim,) for the demo behind ``context``."""
        if not isinstance(context, DemoContext):
            raise TypeError(f"plan() takes the DemoContext of encode_demo(demo), got {type(context).__name__}")
        return self.plan_batch(np.asarray(state)[None], [context], [seed], n_candidates,
                               goals=None if goal is None else [goal], candidates=candidates)[0]

    def warmup(self) -> None:
        """Make the first real requests as fast as later ones (compile, first runs). Default: nothing."""

    def infer_mask(self, demo) -> np.ndarray:
        """The demo's mask alone (``encode_demo(demo).mask``)."""
        return self.encode_demo(demo).mask

    def token_paths(self, context: DemoContext) -> Optional[np.ndarray]:
        """What the demo admits, to draw: (F, H, skill_dim) float32, the path in skill coordinates of
        each token ``context.mask`` admits, in token order. Default: None (nothing to draw)."""
        return None


def check_contexts(contexts: Sequence[DemoContext], n: int, codebook_size: int) -> List[DemoContext]:
    """``contexts`` as a list of ``n`` DemoContexts whose masks have ``codebook_size`` entries."""
    contexts = list(contexts)
    if len(contexts) != n:
        raise ValueError(f"plan_batch: {len(contexts)} demo contexts for {n} states")
    for c in contexts:
        if not isinstance(c, DemoContext):
            raise TypeError(f"plan_batch takes DemoContexts (from encode_demo), got {type(c).__name__}")
        if np.shape(c.mask) != (codebook_size,):
            raise ValueError(f"a context's mask has shape {np.shape(c.mask)}, this planner's ({codebook_size},)")
    return contexts


def no_goals(goals, method: str) -> None:
    """Refuse goals in a planner that does not take them."""
    if goals is not None and any(g is not None for g in goals):
        raise ValueError(f"{method} does not take a goal (its info says takes_goal: False)")


def seed_list(seeds, n: int) -> list:
    """``seeds`` as a list of ``n`` (None when not given)."""
    seeds = [None] * n if seeds is None else list(seeds)
    if len(seeds) != n:
        raise ValueError(f"plan_batch: {len(seeds)} seeds for {n} states")
    return seeds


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
    """One method: how to train it and how to load its artifact folder as a :class:`BasePlanner`.

    ``train(args, spec, data, world_preset) -> summary dict``; ``load(path, plan_overrides=None,
    device="cpu") -> BasePlanner``; ``config(args, spec, world_preset) -> dict``: the resolved
    training configuration (``mstt-train --print-config``); ``add_arguments(parser)``: its own
    ``mstt-train`` flags."""

    name: str
    train: Callable[..., Any]
    load: Callable[..., Any]
    needs_mask: bool = True
    description: str = ""
    add_arguments: Optional[Callable[[Any], None]] = None
    train_devices: tuple = ("cpu",)
    config: Optional[Callable[..., dict]] = None
    recipe: Optional[TrainRecipe] = None     # what a sweep (mstt-sweep) trains it from; None: not swept

    def replace(self, **kw) -> "Method":
        return dataclasses.replace(self, **kw)
