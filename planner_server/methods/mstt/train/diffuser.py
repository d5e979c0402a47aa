"""Train the option diffuser D(tau | s) on observation-action windows of the dataset."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import torch

from planner_server.methods.mstt.config import DiffuserConfig
from planner_server.methods.mstt.models.diffuser import build_diffuser
from planner_server.components.normalize import Normalizer, TrajCodec
from planner_server.methods.mstt.train.common import Checkpointer, StepLogger, Windows, progress


def train_diffuser(win: Windows, cfg: DiffuserConfig, seed: int = 0, log_dir: Optional[Path] = None,
                   resume: bool = False, show_progress: bool = True, device: str = "cpu"):
    """Batches are drawn on the CPU and the model steps on ``device``; it comes back on the CPU."""
    torch.manual_seed(seed)
    dev = torch.device(device)
    obs_norm = Normalizer.fit(win.obs)
    sample = win.starts[torch.randperm(len(win.starts))[:20000]]
    codec = TrajCodec.fit(win.obs_windows(sample), win.act_windows(sample))
    model = build_diffuser(cfg, win.horizon, win.obs.shape[1], win.act.shape[1]).to(dev)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.steps, eta_min=cfg.lr * 0.1)
    ckpt = Checkpointer(log_dir, "diffuser", every=max(1, cfg.steps // 5))
    start = ckpt.load({"model": model}, opt) if resume else 0
    for _ in range(start):
        sched.step()
    log = StepLogger(log_dir / "diffuser_log.csv" if log_dir else None, ["loss"])
    bar = progress(cfg.steps, "diffuser", show_progress, start)
    model.train()
    ema = None
    for step in range(start + 1, cfg.steps + 1):
        t = win.starts[torch.randint(0, len(win.starts), (cfg.batch,))]
        obs = win.obs_windows(t)
        x0 = codec.encode(obs, win.act_windows(t))
        loss = model.loss(x0.to(dev), obs_norm(obs[:, 0]).to(dev))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        ema = loss.item() if ema is None else 0.98 * ema + 0.02 * loss.item()
        if step % 10 == 0 or step == cfg.steps:
            log.log(step, loss=loss.item())
        ckpt.maybe_save(step, {"model": model}, opt)
        bar.update(1)
        if step % 100 == 0:
            bar.set_postfix(loss=f"{ema:.4f}")
    bar.close()
    log.close()
    model.cpu().eval()
    return model, obs_norm, codec, {"final_loss_ema": ema}
