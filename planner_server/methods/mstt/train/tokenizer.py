"""Train the skill tokenizer (Eq. 3) on observation-only windows of the dataset."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import torch

from planner_server.methods.mstt.config import TokenizerConfig
from planner_server.components.tokenizer import SkillTokenizer, build_tokenizer, code_distance
from planner_server.components.normalize import Normalizer
from planner_server.methods.mstt.train.common import Checkpointer, StepLogger, Windows, progress


def codebook_stats(tokens: torch.Tensor, codebook_size: int) -> dict:
    counts = torch.bincount(tokens, minlength=codebook_size).float()
    p = counts / counts.sum()
    nz = p[p > 0]
    return {"codebook_used": int((counts > 0).sum()), "codebook_size": codebook_size,
            "perplexity": float(torch.exp(-(nz * nz.log()).sum()))}


def _speed_windows(win: Windows, t: torch.Tensor, norm: Normalizer, speed_aug: float) -> torch.Tensor:
    """Skill windows, time-rescaled by a random factor (linear interpolation along the stream)."""
    h = win.horizon
    a, b = win.spec.skill_slice
    if speed_aug <= 0:
        return norm(win.obs[t[:, None] + torch.arange(h)][..., a:b])
    f = 1.0 + (torch.rand(len(t)) * 2 - 1) * speed_aug
    tt = t[:, None].float() + f[:, None] * torch.arange(h).float()[None]
    tt = tt.clamp(max=len(win.obs) - 1.001)
    lo = tt.floor().long()
    w = (tt - lo)[..., None]
    x = win.obs[lo][..., a:b] * (1 - w) + win.obs[lo + 1][..., a:b] * w
    return norm(x)


def train_tokenizer(win: Windows, cfg: TokenizerConfig, seed: int = 0, log_dir: Optional[Path] = None,
                    resume: bool = False, show_progress: bool = True, device: str = "cpu"):
    """Batches are drawn on the CPU (same draws on every device) and the model steps on ``device``;
    the trained model comes back on the CPU."""
    torch.manual_seed(seed)
    dev = torch.device(device)
    a, b = win.spec.skill_slice
    norm = Normalizer.fit(win.obs[:, a:b])
    model = build_tokenizer(cfg, win.horizon, b - a).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    ckpt = Checkpointer(log_dir, "tokenizer", every=max(1, cfg.steps // 5))
    start = ckpt.load({"model": model}, opt) if resume else 0
    log = StepLogger(log_dir / "tokenizer_log.csv" if log_dir else None, ["loss", "recon_loss", "aux_loss"])
    # keep the windows that can be time-stretched by the largest factor
    max_len = int((win.horizon - 1) * (1 + cfg.speed_aug)) + 2
    starts = win.starts[win.starts < len(win.obs) - max_len]
    bar = progress(cfg.steps, "tokenizer", show_progress, start)
    model.train()
    for step in range(start + 1, cfg.steps + 1):
        t = starts[torch.randint(0, len(starts), (cfg.batch,))]
        out = model(_speed_windows(win, t, norm, cfg.speed_aug).to(dev))
        opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        opt.step()
        if step % 10 == 0 or step == cfg.steps:
            log.log(step, loss=out["loss"].item(), recon_loss=out["recon_loss"].item(),
                    aux_loss=out["aux_loss"].item())
        ckpt.maybe_save(step, {"model": model}, opt)
        bar.update(1)
        if step % 100 == 0:
            bar.set_postfix(recon=f"{out['recon_loss'].item():.4f}")
    bar.close()
    log.close()
    model.cpu().eval()
    tokens = encode_all(model, win, norm)
    stats = codebook_stats(tokens, model.codebook_size)
    with torch.no_grad():
        t = win.starts[torch.randperm(len(win.starts))[:4096]]
        stats["recon_mse"] = float(model(norm(win.skill_windows(t)))["recon_loss"])
    steps = torch.linalg.norm(win.obs[1:, a:b] - win.obs[:-1, a:b], dim=-1)
    stats["data_speed"] = float(steps.median())
    return model, norm, stats


@torch.no_grad()
def encode_all(model: SkillTokenizer, win: Windows, norm: Normalizer, chunk: int = 8192) -> torch.Tensor:
    """Token of every window start in ``win.starts`` (M,)."""
    out = []
    for i in range(0, len(win.starts), chunk):
        out.append(model.tokens(norm(win.skill_windows(win.starts[i:i + chunk]))))
    return torch.cat(out)


CODE_ERROR_QUANTILES = [round(0.5 + 0.01 * i, 2) for i in range(50)] + [0.995, 0.999]


@torch.no_grad()
def code_error_table(model: SkillTokenizer, win: Windows, norm: Normalizer, chunk: int = 8192) -> dict:
    """Quantiles over the dataset's windows of their distance to their own code's decoded trajectory
    (mean squared, normalized units): how far a window may lie from the code that names it."""
    codes = model.code_trajectories()
    errs = []
    for i in range(0, len(win.starts), chunk):
        w = norm(win.skill_windows(win.starts[i:i + chunk]))
        errs.append(code_distance(w, model.tokens(w), codes))
    e = torch.cat(errs).double()
    q = torch.tensor(CODE_ERROR_QUANTILES, dtype=torch.float64)
    return {"quantiles": CODE_ERROR_QUANTILES, "values": [float(v) for v in torch.quantile(e, q)]}
