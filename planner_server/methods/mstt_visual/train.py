"""Training MSTT on pixels: frame encoder -> skill tokenizer on H-frame windows -> option graph and
masked critic tables. Everything is learned from the frames, actions and rewards of the dataset;
no position is read.

Stages and their outputs (tensors for safetensors):

1. ``encoder``: the CNN (``models.FrameEncoder``) trained on reconstruction + inverse dynamics;
   the dataset's latents z (N+1, d), normalized by their mean/std.
2. ``tokenizer``: an EMA-VQ ``SkillTokenizer`` over windows of H consecutive latents.
3. ``critic``: every dataset window is an option (its H actions, its latents, its token, its
   discounted reward). Its successors are the ``bank`` options starting nearest (in latent space)
   to where it ends — the continuation the data shows is always one of them. The masked critic of
   a mask is the fixed point of the masked backup on this graph (``models.masked_values``), solved
   exactly when a mask is first used; the tables it needs are stored.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Dict, Optional

import numpy as np
import torch

from planner_server.methods.mstt_visual.models import FrameEncoder, encode_frames, knn
from planner_server.methods.mstt.models.tokenizer import SkillTokenizer   # the same VQ-VAE as MSTT


@dataclass
class EncoderConfig:
    latent_dim: int = 16
    width: int = 32
    steps: int = 1500
    batch: int = 128
    lr: float = 1e-3
    w_inverse: float = 0.5
    w_time: float = 0.5           # temporal InfoNCE (frames 1..time_window steps apart are positives)
    time_window: int = 4


@dataclass
class TokenizerConfig:
    codebook_size: int = 64       # measured: 64 beats 240 here (docs/visualnav.md)
    latent_dim: int = 16
    hidden: int = 256
    steps: int = 4000
    batch: int = 256
    lr: float = 1e-3


@dataclass
class PlanConfig:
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
    select: str = "sampled"       # "sampled": n_candidates drawn from the pool, argmax Q among the feasible;
                                  # "nearest": the k_feasible nearest feasible options, argmax Q among them
    k_feasible: int = 8           # (select = nearest) how many of the nearest feasible options compete


@dataclass
class VisualConfig:
    horizon: int = 8
    gamma: float = 0.99
    seed: int = 0
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    tokenizer: TokenizerConfig = field(default_factory=TokenizerConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "VisualConfig":
        d = dict(d)
        return cls(encoder=EncoderConfig(**d.pop("encoder", {})), tokenizer=TokenizerConfig(**d.pop("tokenizer", {})),
                   plan=PlanConfig(**d.pop("plan", {})), **d)

    def set(self, key: str, value) -> None:
        """``section.field`` (or a top-level field) = value, with a clear error for unknown names."""
        part, _, name = key.partition(".")
        obj = getattr(self, part, None) if name else self
        name = name or part
        if obj is None or not hasattr(obj, name):
            raise ValueError(f"unknown setting {key!r}")
        cur = getattr(obj, name)
        setattr(obj, name, type(cur)(value))


def tiny_config() -> VisualConfig:
    c = VisualConfig()
    c.encoder.steps, c.encoder.batch = 60, 32
    c.tokenizer.steps, c.tokenizer.codebook_size = 100, 16
    return c


def _bar(total, desc, show):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", disable=not show, mininterval=1.0)


def train_encoder(frames: np.ndarray, actions: np.ndarray, valid: np.ndarray, cfg: EncoderConfig, seed: int,
                  progress: bool = True) -> tuple:
    """frames (N+1, 12288) uint8, actions (N,) int, valid (N,) -> (encoder, stats)."""
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    enc = FrameEncoder(cfg.latent_dim, cfg.width)
    opt = torch.optim.Adam(enc.parameters(), lr=cfg.lr)
    idx = np.nonzero(valid)[0]
    # positives for the temporal term: k in 1..time_window steps later along valid steps only
    k_max = max(1, cfg.time_window)
    ok = valid.astype(np.int64)
    c = np.concatenate([[0], np.cumsum(ok)])
    reach = np.zeros(len(valid), np.int64)           # how many valid steps follow t contiguously (capped)
    for k in range(1, k_max + 1):
        t = np.arange(len(valid))
        good = (t + k <= len(valid)) & ((c[np.minimum(t + k, len(valid))] - c[t]) == k)
        reach[good] = k
    fr = torch.as_tensor(frames)
    act = torch.as_tensor(actions, dtype=torch.long)
    reach_t = torch.as_tensor(reach)
    bar = _bar(cfg.steps, "encoder", progress)
    stats = {}
    for step in range(cfg.steps):
        b = torch.as_tensor(idx)[torch.randint(len(idx), (cfg.batch,), generator=g)]
        kk = 1 + (torch.rand(len(b), generator=g) * reach_t[b]).long()       # 1..reach steps later
        out = enc.losses(fr[b], fr[b + 1], act[b], cfg.w_inverse, fk=fr[b + kk], w_time=cfg.w_time)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        if step % 50 == 0 or step == cfg.steps - 1:
            stats = {k: round(float(v.detach()), 5) for k, v in out.items()}
            bar.set_postfix(recon=stats["recon"], inv_acc=stats["inverse_acc"])
        bar.update(1)
    bar.close()
    return enc, stats


def window_index(valid: np.ndarray, horizon: int) -> np.ndarray:
    """Starts t whose H steps are valid (so latents t..t+H exist and chain)."""
    ok = valid.astype(np.int64)
    c = np.concatenate([[0], np.cumsum(ok)])
    t = np.arange(0, len(valid) - horizon + 1)
    return t[(c[t + horizon] - c[t]) == horizon]


def train_tokenizer(z: np.ndarray, starts: np.ndarray, horizon: int, cfg: TokenizerConfig, seed: int,
                    progress: bool = True) -> tuple:
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed + 1)
    tok = SkillTokenizer(horizon, z.shape[1], hidden=cfg.hidden, quantizer="vq",
                         codebook_size=cfg.codebook_size, latent_dim=cfg.latent_dim)
    opt = torch.optim.Adam(tok.parameters(), lr=cfg.lr)
    zt = torch.as_tensor(z)
    ar = torch.arange(horizon)
    st = torch.as_tensor(starts)
    bar = _bar(cfg.steps, "tokenizer", progress)
    stats = {}
    for step in range(cfg.steps):
        b = st[torch.randint(len(st), (cfg.batch,), generator=g)]
        out = tok(zt[b[:, None] + ar])
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        if step % 50 == 0 or step == cfg.steps - 1:
            stats = {"recon_loss": round(float(out["recon_loss"].detach()), 5)}
            bar.set_postfix(**stats)
        bar.update(1)
    bar.close()
    tokens = tok.tokens(zt[st[:, None] + ar]).numpy()
    used = np.bincount(tokens, minlength=tok.codebook_size)
    p = used / used.sum()
    stats.update(codes_used=int((used > 0).sum()), perplexity=round(float(np.exp(-(p[p > 0] * np.log(p[p > 0])).sum())), 2))
    return tok, tokens, stats


def option_tables(z: np.ndarray, actions: np.ndarray, rewards: np.ndarray, starts: np.ndarray, tokens: np.ndarray,
                  horizon: int, gamma: float, bank: int, succ_radius: float = 3.0) -> Dict[str, np.ndarray]:
    """Per option (dataset window): start index, token, H action ids, discounted reward until the
    first rewarded step (terminal there: the task ends at the goal), successors (bank nearest starts
    to the end latent; the option that really follows comes first when it exists)."""
    H = horizon
    r = rewards[starts[:, None] + np.arange(H)]                       # (n, H)
    hit = r > 0
    terminal = hit.any(1)
    first = np.where(terminal, hit.argmax(1), H)
    ret = np.where(terminal, gamma ** first, 0.0)
    succ = knn(z[starts + H], z[starts], bank)
    # the latent distance one step of driving moves (median): the scale of "the same state"
    step = float(np.median(np.linalg.norm(z[starts + 1] - z[starts], axis=1)))
    succ_d = np.linalg.norm(z[starts][succ] - z[starts + H][:, None, :], axis=-1)
    pos = {int(t): i for i, t in enumerate(starts)}
    true_next = np.array([pos.get(int(t) + H, -1) for t in starts])
    has = true_next >= 0
    # put the real continuation first (replacing the farthest neighbour when it is not among them)
    for i in np.nonzero(has)[0]:
        row = succ[i]
        if true_next[i] in row:
            row = np.r_[true_next[i], row[row != true_next[i]]]
        else:
            row = np.r_[true_next[i], row[:-1]]
        succ[i] = row
    succ_d = np.linalg.norm(z[starts][succ] - z[starts + H][:, None, :], axis=-1)
    # successors farther than ``radius`` steps of driving are not the same state: dropped from the graph
    # (marked -1), except the true continuation
    far = succ_d > succ_radius * step
    far[has, 0] = False
    succ = np.where(far, -1, succ)
    return {"starts": starts.astype(np.int64), "tokens": tokens.astype(np.int64),
            "actions": actions[starts[:, None] + np.arange(H)].astype(np.int64),
            "ret": ret.astype(np.float64), "terminal": terminal, "succ": succ.astype(np.int64),
            "step_scale": np.array([step])}


def train_all(frames: np.ndarray, actions_onehot: np.ndarray, rewards: np.ndarray, valid: np.ndarray,
              cfg: VisualConfig, progress: bool = True, log: Optional[Callable[[str], None]] = None) -> dict:
    """The whole pipeline on arrays; returns tensors per component, stats and timings."""
    log = log or (lambda s: None)
    frames = np.ascontiguousarray(frames, dtype=np.uint8)
    acts = np.asarray(actions_onehot).argmax(1)
    timings, stats = {}, {}
    t0 = time.perf_counter()
    enc, stats["encoder"] = train_encoder(frames, acts, valid, cfg.encoder, cfg.seed, progress)
    z_raw = encode_frames(enc, frames)
    mean, std = z_raw.mean(0), z_raw.std(0) + 1e-6
    z = (z_raw - mean) / std
    timings["encoder_s"] = round(time.perf_counter() - t0, 2)
    log(f"encoder: {stats['encoder']} in {timings['encoder_s']} s")
    t0 = time.perf_counter()
    starts = window_index(valid, cfg.horizon)
    tok, tokens, stats["tokenizer"] = train_tokenizer(z, starts, cfg.horizon, cfg.tokenizer, cfg.seed, progress)
    timings["tokenizer_s"] = round(time.perf_counter() - t0, 2)
    log(f"tokenizer: {stats['tokenizer']} in {timings['tokenizer_s']} s")
    t0 = time.perf_counter()
    tab = option_tables(z, acts, np.asarray(rewards), starts, tokens, cfg.horizon, cfg.gamma, cfg.plan.bank,
                        cfg.plan.succ_radius)
    timings["critic_s"] = round(time.perf_counter() - t0, 2)
    stats["critic"] = {"n_options": int(len(starts)), "terminal_options": int(tab["terminal"].sum())}
    log(f"critic tables: {stats['critic']} in {timings['critic_s']} s")
    tensors = {
        "encoder": {**{f"model.{k}": v for k, v in enc.state_dict().items()},
                    "norm.mean": torch.as_tensor(mean), "norm.std": torch.as_tensor(std)},
        "tokenizer": {f"model.{k}": v for k, v in tok.state_dict().items()},
        "critic": {"z": torch.as_tensor(z.astype(np.float32)),
                   **{k: torch.as_tensor(v) for k, v in tab.items()}},
    }
    return {"tensors": tensors, "stats": stats, "timings": timings}
