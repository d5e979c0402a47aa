"""Distil the option diffuser into a few-step student (``mstt-train --only distill``).

What the student learns: for a start state s (the dataset's window starts) and one Gaussian draw
x_T, the teacher's ``distill.teacher_steps``-step DDIM sample tau(x_T, s), a deterministic function
of the pair. The student's own ``distill.student_steps``-step DDIM chain from the same x_T is
trained to land there (mean squared error in the normalized trajectory units, back-propagated
through its 1 to 4 steps: "knowledge distillation" of the sampler, Luhman & Luhman 2021, with a
multi-step student). The teacher's results are computed once, for a pool of ``distill.pool`` pairs
(5 % held out to report the fit), and the student starts from the teacher's weights when it has
their shape. Nothing else of the model changes: the student shares the teacher's normalization.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import torch

from planner_server.methods.mstt.config import MSTTConfig
from planner_server.methods.mstt.models.diffuser import OptionDiffuser
from planner_server.methods.mstt.models.student import build_student, ddim_chain, same_shape
from planner_server.methods.mstt.train.common import Checkpointer, StepLogger, Windows, progress
from planner_server.components.normalize import Normalizer


def teacher_pool(teacher: OptionDiffuser, conds: torch.Tensor, steps: int, seed: int, chunk: int = 4096,
                 show_progress: bool = False) -> tuple:
    """(x_T, teacher sample) for each row of ``conds`` (N, obs_dim) normalized: x_T drawn from a
    generator seeded with ``seed`` (so a resumed run rebuilds the same pool)."""
    g = torch.Generator().manual_seed(int(seed))
    xt = torch.randn(len(conds), teacher.x_dim, generator=g)
    out = torch.empty_like(xt)
    bar = progress(len(conds), "distill: teacher", show_progress)
    dev = next(teacher.parameters()).device
    for i in range(0, len(conds), chunk):
        sl = slice(i, i + chunk)
        out[sl] = teacher.sample(conds[sl].to(dev), noise=xt[sl][None].to(dev), steps=steps, sampler="ddim").cpu()
        bar.update(len(conds[sl]))
    bar.close()
    return xt, out


def cached_pool(folder: Optional[Path], teacher: OptionDiffuser, conds: torch.Tensor, steps: int, seed: int,
                show_progress: bool) -> tuple:
    """:func:`teacher_pool`, kept in the work folder (``distill_pool.safetensors``) for the next run of
    the stage with the same teacher weights, start states, teacher steps and seed."""
    import hashlib

    from safetensors.torch import load_file, save_file

    h = hashlib.sha256(f"{steps}/{seed}".encode())
    for k, v in sorted(teacher.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    h.update(conds.contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    key = h.hexdigest()
    path = Path(folder) / "distill_pool.safetensors" if folder is not None else None
    if path is not None and path.is_file():
        from safetensors import safe_open

        with safe_open(str(path), "pt") as f:
            same = (f.metadata() or {}).get("key") == key
        if same:
            t = load_file(str(path))
            return t["x_T"], t["teacher"]
    xt, target = teacher_pool(teacher, conds, steps, seed, show_progress=show_progress)
    if path is not None:
        save_file({"x_T": xt, "teacher": target}, str(path), metadata={"key": key})
    return xt, target


@torch.no_grad()
def chain_mse(model: OptionDiffuser, xt: torch.Tensor, cond: torch.Tensor, target: torch.Tensor, steps: int,
              chunk: int = 8192) -> float:
    """Mean squared error of ``model``'s ``steps``-step DDIM samples from ``xt`` against ``target``."""
    dev = next(model.parameters()).device
    tot = 0.0
    for i in range(0, len(xt), chunk):
        sl = slice(i, i + chunk)
        x = model.sample(cond[sl].to(dev), noise=xt[sl][None].to(dev), steps=steps, sampler="ddim").cpu()
        tot += float(((x - target[sl]) ** 2).sum())
    return tot / target.numel()


def train_distill(win: Windows, teacher: OptionDiffuser, obs_norm: Normalizer, cfg: MSTTConfig, seed: int = 0,
                  log_dir: Optional[Path] = None, resume: bool = False, show_progress: bool = True,
                  device: str = "cpu"):
    """The student of ``teacher`` (on the CPU, eval mode) and its statistics: the held-out fit
    (``holdout_mse``) against the fit of the teacher's own chain at the student's step count
    (``teacher_same_steps_mse``, what distilling gains), and the pool and step counts."""
    dc = cfg.distill
    k = dc.student_steps
    big_k = dc.teacher_steps or teacher.n_steps
    torch.manual_seed(seed)
    dev = torch.device(device)
    teacher = teacher.to(dev).eval()
    g = torch.Generator().manual_seed(int(seed) + 1)
    idx = win.starts[torch.randint(0, len(win.starts), (dc.pool,), generator=g)]
    conds = obs_norm(win.obs[idx])
    xt, target = cached_pool(log_dir, teacher, conds, big_k, seed + 2, show_progress)
    n_hold = max(1, dc.pool // 20)
    tr = slice(0, dc.pool - n_hold)
    ho = slice(dc.pool - n_hold, dc.pool)
    student = build_student(cfg, teacher.horizon, teacher.obs_dim, teacher.act_dim).to(dev)
    from_teacher = same_shape(student, teacher)
    if from_teacher:
        student.load_state_dict(teacher.state_dict())
    opt = torch.optim.AdamW(student.parameters(), lr=dc.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=dc.steps, eta_min=dc.lr * 0.1)
    ckpt = Checkpointer(log_dir, "distill", every=max(1, dc.steps // 5))
    start = ckpt.load({"model": student}, opt) if resume else 0
    for _ in range(start):
        sched.step()
    log = StepLogger(log_dir / "distill_log.csv" if log_dir else None, ["loss"])
    bar = progress(dc.steps, "distill", show_progress, start)
    n_train = dc.pool - n_hold
    student.train()
    ema = None
    for step in range(start + 1, dc.steps + 1):
        b = torch.randint(0, n_train, (dc.batch,))
        x = ddim_chain(student, xt[b].to(dev), conds[b].to(dev), k)
        loss = ((x - target[b].to(dev)) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(student.parameters(), 1.0)
        opt.step()
        sched.step()
        ema = loss.item() if ema is None else 0.98 * ema + 0.02 * loss.item()
        if step % 10 == 0 or step == dc.steps:
            log.log(step, loss=loss.item())
        ckpt.maybe_save(step, {"model": student}, opt)
        bar.update(1)
        if step % 100 == 0:
            bar.set_postfix(loss=f"{ema:.4f}")
    bar.close()
    log.close()
    student.eval()
    stats = {"student_steps": k, "teacher_steps": big_k, "pool": dc.pool, "steps": dc.steps,
             "from_teacher_weights": from_teacher, "final_loss_ema": ema,
             "holdout_mse": chain_mse(student, xt[ho], conds[ho], target[ho], k),
             "teacher_same_steps_mse": chain_mse(teacher, xt[ho], conds[ho], target[ho], k)}
    return student.cpu(), stats



STUDENT_KEYS = ("student_steps", "teacher_steps", "hidden", "n_layers")


def student_identity(cfg: MSTTConfig, work: Path) -> dict:
    """What a trained student is bound to: a digest of the diffuser stage's tensors it was distilled
    from and the config fields that shape it (kept in ``stage_distill.json``)."""
    import hashlib

    from safetensors.torch import load_file

    h = hashlib.sha256()
    for k, v in sorted(load_file(str(Path(work) / "stage_diffuser.safetensors")).items()):
        h.update(k.encode())
        h.update(v.contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    d = cfg.to_dict()["distill"]
    return {"teacher_sha256": h.hexdigest(), "distill": {k: d[k] for k in STUDENT_KEYS}}


def student_mismatch(cfg: MSTTConfig, work: Path) -> Optional[str]:
    """None if the work folder's student belongs to its diffuser stage and to this config, else why not."""
    import json

    have = json.loads((Path(work) / "stage_distill.json").read_text())
    want = student_identity(cfg, work)
    if have.get("teacher_sha256") != want["teacher_sha256"]:
        return "the diffuser was retrained after it"
    diff = [f"distill.{k}={have.get('distill', {}).get(k)} (this config: {v})"
            for k, v in want["distill"].items() if have.get("distill", {}).get(k) != v]
    return ("it was trained with " + ", ".join(diff)) if diff else None
