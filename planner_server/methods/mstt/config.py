"""MSTT's configuration: dataclasses for the three components and the planner, validated with clear
messages. A world's own settings live beside its spec (``World.train_presets["mstt"]``) and reach
training through its dataset; ``preset`` stacks defaults, the world's preset, ``tiny`` and ``--set``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, List, Mapping, Optional

from planner_server.components.config import Config, ConfigError, check as _check

__all__ = ["ConfigError", "MSTTConfig", "TINY", "preset"]


@dataclass
class TokenizerConfig(Config):
    quantizer: str = "vq"                # "vq" (EMA codebook, dead-code re-seeding) or "fsq" (measured: docs/method.md)
    fsq_levels: List[int] = field(default_factory=lambda: [8, 6, 5])
    codebook_size: int = 240             # for "vq" (FSQ's size is the product of its levels)
    latent_dim: int = 8                  # for "vq"
    beta: float = 0.25
    hidden: int = 256
    n_layers: int = 3
    steps: int = 3000
    batch: int = 512
    lr: float = 1e-3
    speed_aug: float = 0.5               # train on windows time-rescaled by U(1-a, 1+a)

    def validate(self):
        _check(self.quantizer in ("fsq", "vq"), f"tokenizer.quantizer must be 'fsq' or 'vq', got {self.quantizer!r}")
        _check(all(int(v) >= 2 for v in self.fsq_levels), "tokenizer.fsq_levels must all be >= 2")
        _check(self.codebook_size >= 2, "tokenizer.codebook_size must be >= 2")
        _check(self.steps >= 1 and self.batch >= 1, "tokenizer.steps and batch must be >= 1")
        _check(0 <= self.speed_aug < 1, "tokenizer.speed_aug must be in [0, 1)")


@dataclass
class DiffuserConfig(Config):
    hidden: int = 256
    n_layers: int = 4
    n_steps: int = 16
    predict: str = "x0"                  # "x0" (clean trajectory) or "eps" (noise)
    steps: int = 6000
    batch: int = 256
    lr: float = 5e-4

    def validate(self):
        _check(self.n_steps >= 1, "diffuser.n_steps must be >= 1")
        _check(self.predict in ("x0", "eps"), f"diffuser.predict must be 'x0' or 'eps', got {self.predict!r}")
        _check(self.hidden >= 8 and self.n_layers >= 2, "diffuser.hidden >= 8 and n_layers >= 2")
        _check(self.steps >= 1 and self.batch >= 1, "diffuser.steps and batch must be >= 1")


@dataclass
class DistillConfig(Config):
    """The few-step student of the option diffuser (``plan.sampler=distilled``; trained by
    ``mstt-train --only distill`` from the diffuser stage, see ``train/distill.py``)."""
    student_steps: int = 1               # the student's denoising steps (1 to 4), what plan.sample_steps means for it
    teacher_steps: int = 0               # the teacher's DDIM steps whose result the student learns (0 = diffuser.n_steps)
    hidden: int = 0                      # the student's width (0 = the teacher's; then it starts from the teacher's weights)
    n_layers: int = 0                    # its linear layers (0 = the teacher's)
    pool: int = 262144                   # (start state, x_T) pairs whose teacher results are computed once
    steps: int = 20000
    batch: int = 512
    lr: float = 3e-4

    def validate(self):
        _check(1 <= self.student_steps <= 4, "distill.student_steps must be in [1, 4]")
        _check(self.teacher_steps >= 0, "distill.teacher_steps must be >= 0 (0 = diffuser.n_steps)")
        _check(self.hidden == 0 or self.hidden >= 8, "distill.hidden must be 0 (the teacher's) or >= 8")
        _check(self.n_layers == 0 or self.n_layers >= 2, "distill.n_layers must be 0 (the teacher's) or >= 2")
        _check(self.pool >= 16 and self.steps >= 1 and self.batch >= 1, "distill.pool >= 16, steps and batch >= 1")


@dataclass
class CriticConfig(Config):
    hidden: int = 256
    n_layers: int = 3
    mask_emb: int = 128
    steps: int = 4000
    batch: int = 256
    lr: float = 3e-4
    bank_size: int = 16                  # target candidates per dataset end state (nearest dataset options)
    tau: float = 0.005                   # Polyak rate of the target critics
    target_noise: float = 0.05           # std of the clipped Gaussian on the chosen target option (normalized)
    target_noise_clip: float = 0.1
    mask_kind: str = "stretch"           # "stretch" (tokens of a random stretch of driving) | "bernoulli" | "mixed"
    stretch_min: int = 100
    stretch_max: int = 400
    mask_extra: float = 0.05             # fraction of random tokens added to a stretch mask
    own_stretch: float = 0.5             # probability the stretch contains the sample's own option
    holdout: float = 0.05
    # value where no target option is feasible: "terminal_reward" = r(s') (Eq. 2, right for rewards >= 0);
    # "min_return" = the worst return r_min / (1 - gamma) (a dead end must not look good when rewards are < 0)
    dead_end: str = "terminal_reward"
    # an end state that earns the best reward of the data is absorbing: V = r_max / (1 - gamma), as if
    # the agent stayed there (a goal one can hold; the source data passes through goals and leaves,
    # so without this a goal visit is worth only the few steps spent inside it). Off by default.
    absorb_best_reward: bool = False
    # Q = (rewards of the option's own states, computed from them with the task's reward function)
    # + what the heads learn (the end state's reward and the masked value beyond). Off by default.
    known_reward: bool = False
    # Route masks (the shape of a demo's mask): this share of the samples whose data path reaches the
    # best reward within ``route_max`` steps gets the tokens of that path (from a little before the
    # sample's option to the arrival) plus the stay codes there (``plan.stay_radius``). 0 = off.
    route_masks: float = 0.0
    route_max: int = 400
    # Goal-conditioned critic Q(s, o, m, g): one set of weights for every goal. Goals are relabelled
    # from the source data per sample: with probability ``goal_stretch_end`` (samples whose mask is a
    # stretch holding their own option) the point where that stretch ends, as a demo's mask ends at
    # its goal; else with probability ``goal_future`` a state the same trajectory reaches within
    # ``goal_future_max`` steps of the option's start; else any dataset state. The reward, the
    # known-reward rule and absorption are taken against that goal with the world's goal radius.
    goal_conditioned: bool = False
    goal_stretch_end: float = 0.6
    goal_future: float = 0.6
    goal_future_max: int = 400

    def validate(self):
        _check(self.mask_kind in ("stretch", "bernoulli", "mixed"),
               f"critic.mask_kind must be stretch, bernoulli or mixed, got {self.mask_kind!r}")
        _check(self.bank_size >= 1, "critic.bank_size must be >= 1")
        _check(0 < self.tau <= 1, "critic.tau must be in (0, 1]")
        _check(0 < self.stretch_min <= self.stretch_max, "critic.stretch_min <= stretch_max, both > 0")
        _check(0 <= self.holdout < 0.5, "critic.holdout must be in [0, 0.5)")
        _check(0 <= self.route_masks <= 1 and self.route_max >= 1, "critic.route_masks in [0, 1], route_max >= 1")
        _check(self.dead_end in ("terminal_reward", "min_return"), "critic.dead_end: terminal_reward or min_return")
        _check(0 <= self.goal_stretch_end <= 1 and 0 <= self.goal_future <= 1,
               "critic.goal_stretch_end and critic.goal_future must be in [0, 1]")
        _check(self.goal_future_max >= 1, "critic.goal_future_max must be >= 1")
        _check(not (self.goal_conditioned and self.route_masks > 0),
               "critic.route_masks is for a critic of the world's fixed goal: set it to 0 with critic.goal_conditioned")


SAMPLERS = ("ddpm", "ddim", "distilled")
SAMPLE_DTYPES = ("float32", "bfloat16", "auto", "int8", "auto_int8")


@dataclass
class PlanConfig(Config):
    n_candidates: int = 32               # per decision; 64 returns a little more, at 1.5x the latency
    max_rounds: int = 2                  # K: resample rounds when no candidate is feasible
    fallback_quantile: float = 0.25      # fallback: best Q among this share of candidates nearest a feasible code
    execution: str = "open_loop"         # "open_loop" (the option's actions) or "track" (PD on its states)
    replan_every: int = 16               # steps of each option executed before the next decision (H = paper)
    # Demos are resampled by arc length at these multiples of the dataset's median speed and the
    # tokens of all resamplings are united: a demo says where one can go, not how fast ([] = as given).
    demo_speeds: List[float] = field(default_factory=lambda: [0.6, 0.8, 1.0, 1.2])
    # > 0: a candidate is feasible only if it also lies within this quantile of the dataset windows'
    # distances to their own code's decoded trajectory (a token names it well); 0 = the token alone
    code_error_quantile: float = 0.0
    # A demo that ends at a point implies staying there: the mask also admits the "stay" tokens of
    # the demo's end point, i.e. the token of a window resting there and every code whose decoded
    # trajectory lies within ``stay_radius`` of it (0 = the world's goal radius, a spec field).
    # On by measurement (docs/method.md, "Demo robustness"); a radius of 1.5x the goal's was worse.
    stay_tokens: bool = True
    stay_radius: float = 0.0
    # Progress along the demo as part of the decision (methods/mstt/progress.py): each feasible
    # candidate scores Q + w * (1 - gamma) * (demo arc length gained - c * distance off the demo)
    # / max_step at its state ``replan_every`` steps ahead: a full step of progress is worth w steps
    # of reward. The demo polyline travels with the mask (``Planner.demo_guide``). 0 = off (Q alone,
    # the paper's Algorithm 2). Measured: docs/method.md, "Demo robustness".
    progress_weight: float = 10.0
    progress_off_weight: float = 0.5
    # > 0: candidates whose scored state lies farther than this from the demo rank below those
    # inside (corner cutting stays within the tube); 0 = no tube
    progress_tube: float = 0.0
    # Precision of the option diffuser's network while sampling candidates: "float32", "bfloat16"
    # (the update arithmetic stays float32), or "auto" = bfloat16 where the hardware runs it fast
    # (a CUDA device, or a CPU with AMX / AVX512-BF16) and float32 elsewhere; "int8" (CPU only):
    # its linear layers dynamically quantized to int8 (torch.ao, the update arithmetic in float32);
    # "auto_int8": as "auto", but int8 instead of float32 on a CPU without fast bfloat16.
    # Measured per world (docs/method.md, "Speed of one decision").
    sample_dtype: str = "float32"
    # Denoising steps per candidate at test time: 0 = the diffuser's trained schedule (diffuser.n_steps,
    # 16 in the paper); fewer visit that many of its timesteps, evenly spread, by ``sampler``'s update
    # between them (training is unchanged). Measured per world (docs/method.md, "Speed of one decision").
    sample_steps: int = 0
    # The sampler those steps take: "ddpm", the (strided) DDPM posterior, drawing fresh noise at
    # every step; "ddim", its deterministic eta = 0 update, whose only draw is the start x_T
    # (training is unchanged; measured per world in docs/method.md, "Speed of one decision");
    # "distilled", the few-step student (distill.*; the artifact folder's student.safetensors) taking
    # its distill.student_steps DDIM steps from the same x_T, so sample_steps is 0 or that number.
    sampler: str = "ddpm"

    def validate(self):
        _check(1 <= self.n_candidates <= 4096, "plan.n_candidates must be in [1, 4096]")
        _check(self.max_rounds >= 1, "plan.max_rounds must be >= 1")
        _check(0 < self.fallback_quantile <= 1, "plan.fallback_quantile must be in (0, 1]")
        _check(self.replan_every >= 1, "plan.replan_every must be >= 1")
        _check(self.execution in ("track", "open_loop"), "plan.execution must be 'track' or 'open_loop'")
        _check(all(0.05 <= float(v) <= 20 for v in self.demo_speeds), "plan.demo_speeds must lie in [0.05, 20]")
        _check(self.code_error_quantile == 0 or 0.5 <= self.code_error_quantile <= 0.999,
               "plan.code_error_quantile must be 0 (off) or in [0.5, 0.999]")
        _check(self.stay_radius >= 0, "plan.stay_radius must be >= 0 (0 = the world's goal radius)")
        _check(self.progress_weight >= 0 and self.progress_off_weight >= 0 and self.progress_tube >= 0,
               "plan.progress_weight, plan.progress_off_weight and plan.progress_tube must be >= 0")
        _check(self.sample_dtype in SAMPLE_DTYPES,
               f"plan.sample_dtype must be one of {', '.join(SAMPLE_DTYPES)}, got {self.sample_dtype!r}")
        _check(self.sample_steps >= 0, "plan.sample_steps must be >= 0 (0 = the trained diffuser.n_steps)")
        _check(self.sampler in SAMPLERS, f"plan.sampler must be one of {', '.join(SAMPLERS)}, got {self.sampler!r}")


@dataclass
class MSTTConfig(Config):
    env: str = ""                        # the world (set from its spec by preset())
    seed: int = 0
    horizon: int = 32
    tokenizer: TokenizerConfig = field(default_factory=TokenizerConfig)
    diffuser: DiffuserConfig = field(default_factory=DiffuserConfig)
    critic: CriticConfig = field(default_factory=CriticConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)
    distill: DistillConfig = field(default_factory=DistillConfig)

    def validate(self) -> "MSTTConfig":
        _check(self.horizon >= 2, "horizon must be >= 2")
        for part in (self.tokenizer, self.diffuser, self.critic, self.plan, self.distill):
            part.validate()
        _check(self.plan.sample_steps <= self.diffuser.n_steps,
               f"plan.sample_steps ({self.plan.sample_steps}) must not exceed the trained diffuser.n_steps "
               f"({self.diffuser.n_steps}); 0 = all of them")
        _check(self.distill.teacher_steps <= self.diffuser.n_steps and self.distill.student_steps <= self.diffuser.n_steps,
               f"distill.teacher_steps and student_steps must not exceed diffuser.n_steps ({self.diffuser.n_steps})")
        _check(self.plan.sampler != "distilled" or self.plan.sample_steps in (0, self.distill.student_steps),
               f"plan.sampler=distilled takes the student's own {self.distill.student_steps} steps "
               f"(distill.student_steps): plan.sample_steps must be 0 or {self.distill.student_steps}, "
               f"got {self.plan.sample_steps}")
        return self

    @classmethod
    def tiny(cls) -> "MSTTConfig":
        """The tiny sizes over the defaults (with a world, ``preset(spec, size="tiny")`` applies them over
        its preset)."""
        return cls().with_overrides(TINY)


# The tiny configuration (tests: seconds on 2 cores), applied over the world's preset.
TINY = {"tokenizer.hidden": 64, "tokenizer.steps": 150, "tokenizer.batch": 128,
        "diffuser.hidden": 64, "diffuser.n_layers": 3, "diffuser.steps": 150, "diffuser.batch": 64,
        "critic.hidden": 64, "critic.mask_emb": 32, "critic.steps": 100, "critic.batch": 64, "critic.bank_size": 4,
        "plan.n_candidates": 16, "plan.max_rounds": 2,
        "distill.pool": 2048, "distill.steps": 100, "distill.batch": 64}


def preset(spec, world_preset: Optional[Mapping[str, Any]] = None, size: str = "full",
           overrides: Optional[Mapping[str, Any]] = None) -> MSTTConfig:
    """The configuration for a world: the defaults above, the world's own preset (dotted
    ``section.field`` overrides kept beside its spec, carried by its datasets), ``size`` ("full" or
    "tiny"), then the user's ``--set`` overrides. Unknown fields are errors."""
    from shared.overrides import OverrideError, apply_overrides

    if size not in ("full", "tiny"):
        raise ConfigError(f"unknown preset size {size!r} (full or tiny)")
    d = MSTTConfig(env=spec.name, horizon=spec.horizon).to_dict()
    try:
        d = apply_overrides(d, dict(world_preset or {}), f"mstt config ({spec.name} preset)")
        if size == "tiny":
            d = apply_overrides(d, TINY, "mstt config")
        d = apply_overrides(d, dict(overrides or {}), "mstt config")
    except OverrideError as e:
        raise ConfigError(str(e)) from None
    return MSTTConfig.from_dict(d)
