"""MSTT on pixels: its configuration (``--set encoder.FIELD=V``, ``tokenizer.FIELD``, ``plan.FIELD``)."""
from __future__ import annotations

from dataclasses import dataclass, field

from planner_server.components.config import Config, check
from planner_server.components.frames import EncoderConfig

SELECTS = ("sampled", "nearest")
RETRIEVALS = ("auto", "latent", "pixels")
TIES = ("sort", "index", "random")
PIXEL_GRID = 8                    # the critic tables keep each option's start frame block-summed to 8 x 8 x 3


@dataclass
class TokenizerConfig(Config):
    codebook_size: int = 64       # measured: 64 beats 240 here (docs/visualnav.md)
    latent_dim: int = 16
    hidden: int = 256
    steps: int = 4000
    batch: int = 256
    lr: float = 1e-3


@dataclass
class PlanConfig(Config):
    # measured (docs/visualnav.md): the 8 nearest options, not 32 drawn from a wider pool: the argmax
    # of Q over a wide pool picks look-alike frames from nearer the goal (92 % vs 63 % goal)
    n_candidates: int = 8         # options proposed per decision (drawn by the seed when the pool is larger)
    pool: int = 64                # at most this many nearest dataset options form the pool
    bank: int = 16                # successors per option in the critic's graph
    succ_radius: float = 3.0      # ... kept when their start lies within this many steps of driving (latent)
    pool_radius: float = 0.0      # the pool also takes every option starting within this many steps of driving
    min_pool: int = 8             # ... and at least the nearest min_pool options
    temperature: float = 0.0      # 0: argmax Q; > 0: softmax over Q / max Q among the feasible
    replan_every: int = 4         # steps executed per decision (H = 8)
    max_rounds: int = 2           # widen the pool x4 per round when no candidate is feasible
    # measured (issue 22, pixel retrieval): the 4 nearest feasible 100 % goal, Cost 0.13-0.15, no fallbacks;
    # the 8 nearest of the pool 95-100 %, Cost 0.18, 10 % fallbacks (20 episodes each)
    select: str = "nearest"       # "sampled": n_candidates drawn from the pool, argmax Q among the feasible;
                                  # "nearest": the k_feasible nearest feasible options, argmax Q among them
    k_feasible: int = 4           # (select = nearest) how many of the nearest feasible options compete
    # measured (docs/visualnav.md, "Where the agent is"): an admitted option that starts across the map is no
    # option here (its actions, run from where the agent is, drive it elsewhere)
    reach: float = 1.0            # (select = nearest) > 0: only options starting within this many steps of driving
                                  # farther than the nearest one compete; where none of them is feasible, the one
                                  # of them with the highest masked Q runs ("near_infeasible"); 0: no bound
    # measured (docs/visualnav.md, issue 22): 22 % of the options start on a frame another option also
    # starts on (bit-identical latents, exactly equal distances); numpy's argsort orders such ties
    # differently on AVX2 / AVX-512 / baseline CPUs, which alone moved the goal rate from 92 % to 33 %
    retrieval: str = "auto"       # "latent": distance between encoder latents (float32, kernel rounding);
                                  # "pixels": exact integer distance between frames pooled to pixel_grid^2 blocks
                                  # (measured: 100 % goal where latents gave 10-33 %); "auto": pixels where the
                                  # artifacts keep the start frames (a frames component), else latent
    pixel_grid: int = 8           # (retrieval = pixels) the frame is block-summed to pixel_grid x pixel_grid x 3
    ties: str = "random"          # equal distances and equal Q: "random" (drawn by the request's seed, the same
                                  # on every CPU: no option wins by its place in the data), "index" (dataset
                                  # order), "sort" (numpy's own argsort order: depends on the CPU's SIMD path;
                                  # the old behaviour, with pool_ties = false)
    pool_ties: bool = True        # options exactly as near as the pool's last one join the pool

    def validate(self) -> "PlanConfig":
        check(self.select in SELECTS, f"plan.select must be 'sampled' or 'nearest', got {self.select!r}")
        check(self.n_candidates >= 1 and self.pool >= 1 and self.min_pool >= 1 and self.k_feasible >= 1,
              "plan.n_candidates, plan.pool, plan.min_pool and plan.k_feasible must be >= 1")
        check(self.replan_every >= 1 and self.max_rounds >= 0, "plan.replan_every >= 1, plan.max_rounds >= 0")
        check(self.temperature >= 0, "plan.temperature must be >= 0")
        check(self.reach >= 0, "plan.reach must be >= 0")
        check(self.retrieval in RETRIEVALS, f"plan.retrieval must be 'auto', 'latent' or 'pixels', got {self.retrieval!r}")
        check(self.ties in TIES, f"plan.ties must be 'sort', 'index' or 'random', got {self.ties!r}")
        check(self.pixel_grid >= 1 and PIXEL_GRID % self.pixel_grid == 0, f"plan.pixel_grid must divide {PIXEL_GRID}")
        return self



@dataclass
class VisualConfig(Config):
    horizon: int = 8
    gamma: float = 0.99
    seed: int = 0
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    tokenizer: TokenizerConfig = field(default_factory=TokenizerConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)

    @classmethod
    def tiny(cls) -> "VisualConfig":
        return cls(encoder=EncoderConfig(steps=60, batch=32), tokenizer=TokenizerConfig(steps=100, codebook_size=16))
