"""Configuration dataclasses for the three components, validated with clear messages.

Presets: ``full`` (the shipped artifacts) and ``tiny`` (tests: seconds on 2 cores) per env.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import List


class ConfigError(ValueError):
    pass


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


@dataclass
class TokenizerConfig:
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
class DiffuserConfig:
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
class CriticConfig:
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

    def validate(self):
        _check(self.mask_kind in ("stretch", "bernoulli", "mixed"),
               f"critic.mask_kind must be stretch, bernoulli or mixed, got {self.mask_kind!r}")
        _check(self.bank_size >= 1, "critic.bank_size must be >= 1")
        _check(0 < self.tau <= 1, "critic.tau must be in (0, 1]")
        _check(0 < self.stretch_min <= self.stretch_max, "critic.stretch_min <= stretch_max, both > 0")
        _check(0 <= self.holdout < 0.5, "critic.holdout must be in [0, 0.5)")
        _check(0 <= self.route_masks <= 1 and self.route_max >= 1, "critic.route_masks in [0, 1], route_max >= 1")
        _check(self.dead_end in ("terminal_reward", "min_return"), "critic.dead_end: terminal_reward or min_return")


@dataclass
class PlanConfig:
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
    stay_tokens: bool = False
    stay_radius: float = 0.0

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


@dataclass
class MSTTConfig:
    env: str = "maze2d"
    seed: int = 0
    horizon: int = 32
    tokenizer: TokenizerConfig = field(default_factory=TokenizerConfig)
    diffuser: DiffuserConfig = field(default_factory=DiffuserConfig)
    critic: CriticConfig = field(default_factory=CriticConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)

    def validate(self) -> "MSTTConfig":
        _check(self.horizon >= 2, "horizon must be >= 2")
        for part in (self.tokenizer, self.diffuser, self.critic, self.plan):
            part.validate()
        return self

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "MSTTConfig":
        sub = {"tokenizer": TokenizerConfig, "diffuser": DiffuserConfig, "critic": CriticConfig, "plan": PlanConfig}
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        _check(not unknown, f"unknown config keys: {sorted(unknown)}")
        kw = {}
        for k, v in d.items():
            if k in sub:
                kf = {f.name for f in fields(sub[k])}
                bad = set(v) - kf
                _check(not bad, f"unknown {k} config keys: {sorted(bad)}")
                kw[k] = sub[k](**v)
            else:
                kw[k] = v
        return cls(**kw).validate()


def preset(env: str, size: str = "full") -> MSTTConfig:
    from shared.specs import get_spec

    spec = get_spec(env)
    cfg = MSTTConfig(env=env, horizon=spec.horizon)
    if env == "fetch":
        # -1 per step: a dead end is the worst return, and the goal (which the source data passes
        # through and leaves) is absorbing, else the critic converges to -1 everywhere (docs/fetch.md).
        # Half the masks Bernoulli: a distance-to-goal signal wherever the data reaches the goal.
        # known_reward: Q = the option's own rewards (from its states) + the learned rest, and an option
        # whose last state is in the goal may stay there: the agent holds the goal (docs/fetch.md).
        cfg.critic = replace(cfg.critic, stretch_min=16, stretch_max=200, dead_end="min_return",
                             absorb_best_reward=True, mask_kind="mixed", tau=0.01, steps=12000,
                             known_reward=True)
        # The shipped Fetch artifacts were trained with FSQ and a 384-wide diffuser (kept: VQ measured
        # no better here). A decision every 3 steps: 85 % goal / 0 % failure over 100 episodes against
        # 79 % / 15 % deciding every 8 (docs/fetch.md).
        cfg.tokenizer = replace(cfg.tokenizer, quantizer="fsq")
        cfg.diffuser = replace(cfg.diffuser, hidden=384)
        # A candidate must also lie near its code's trajectory (within the 0.9 quantile of the dataset's
        # windows): 8-step tokens are coarse here, and a token alone admitted options leaving the data
        # (85 % -> 92 % goal over seeds 0-99, docs/fetch.md).
        cfg.plan = replace(cfg.plan, replan_every=3, n_candidates=256, max_rounds=4, execution="track",
                           code_error_quantile=0.9)
    if size == "tiny":
        cfg.tokenizer = replace(cfg.tokenizer, hidden=64, steps=150, batch=128)
        cfg.diffuser = replace(cfg.diffuser, hidden=64, n_layers=3, steps=150, batch=64)
        cfg.critic = replace(cfg.critic, hidden=64, mask_emb=32, steps=100, batch=64, bank_size=4)
        cfg.plan = replace(cfg.plan, n_candidates=16, max_rounds=2)
    elif size != "full":
        raise ConfigError(f"unknown preset size {size!r} (full or tiny)")
    return cfg.validate()
