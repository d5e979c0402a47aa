"""DARA: offline dynamics-aware reward augmentation, with IQL as the offline RL learner.

1. Two domain classifiers on source (label 0) and target (label 1) transitions, balanced batches:
   ``q(target | s, a, s')`` and ``q(target | s, a)``. With logits ``l``,
   ``log q(tgt|.) - log q(src|.) = l``, so ``delta_r = l_sas - l_sa``, clipped to [-10, 10] (as in
   DARC/DARA, the classifiers see inputs with Gaussian noise, ``classifier_noise`` in normalized units).
2. Source rewards become ``r + eta * delta_r`` (eta = 0.1); target rewards stay. The reward is the
   world's task reward from the spec (``spec.reward`` of the next state's skill part).
3. IQL (Kostrikov et al. 2022) on batches drawn half from the source and half from the target data:
   expectile 0.7 for V, twin Q with a Polyak target, advantage-weighted policy extraction with
   temperature 3 (weights clipped at 100); the policy is deterministic (a fixed-variance Gaussian,
   i.e. weighted MSE), and the planner acts with it.
"""
from __future__ import annotations

import time

import numpy as np
import torch

from planner_server import artifacts as art
from planner_server.components.config import resolve
from planner_server.components.nn import relu_mlp
from planner_server.components.normalize import Normalizer
from planner_server.components.training import adam, autocast, load_target_data, progress_bar, train_dtype
from planner_server.methods.dara.config import DARAConfig
from planner_server.methods.dara.model import Transitions, classifiers, delta_r
from shared.specs import WorldSpec


def _classifiers(src: Transitions, tgt: Transitions, s_norm: Normalizer, cfg: DARAConfig, spec: WorldSpec,
                 g: torch.Generator, show: bool, dtype=None):
    c_sas, c_sa = classifiers(spec, cfg)
    opt = adam(list(c_sas.parameters()) + list(c_sa.parameters()), cfg.lr, cfg.fused_adam)
    bce = torch.nn.BCEWithLogitsLoss()
    half = cfg.batch // 2
    bar = progress_bar(cfg.classifier_steps, "dara classifiers", show)
    acc = []
    for _ in range(cfg.classifier_steps):
        i = torch.randint(len(src), (half,), generator=g)
        j = torch.randint(len(tgt), (half,), generator=g)
        s = s_norm(torch.cat([src.s[i], tgt.s[j]]))
        a = torch.cat([src.a[i], tgt.a[j]])
        s2 = s_norm(torch.cat([src.s2[i], tgt.s2[j]]))
        y = torch.cat([torch.zeros(half), torch.ones(half)])
        n = lambda x: x + cfg.classifier_noise * torch.randn(x.shape, generator=g)  # noqa: E731
        with autocast(dtype):
            l_sas = c_sas(torch.cat([n(s), a, n(s2)], -1)).squeeze(-1).float()
            l_sa = c_sa(torch.cat([n(s), a], -1)).squeeze(-1).float()
        loss = bce(l_sas, y) + bce(l_sa, y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        acc.append(float(((l_sas > 0).float() == y).float().mean()))
        bar.update(1)
    bar.close()
    return c_sas.eval(), c_sa.eval(), float(np.mean(acc[-100:])) if acc else None


def train_dara(args, spec: WorldSpec, data, world_preset=None) -> dict:
    torch.manual_seed(args.seed)
    cfg = resolve(DARAConfig, args, world_preset)
    dtype = train_dtype(cfg.train_dtype, "dara.train_dtype")
    target = load_target_data(getattr(args, "target_data", None), spec)
    t0, c0 = time.perf_counter(), time.process_time()
    g = torch.Generator().manual_seed(args.seed)
    src, tgt = Transitions(data, spec), Transitions(target, spec)
    s_norm = Normalizer.fit(torch.cat([src.s, tgt.s]))
    show = not args.quiet
    c_sas, c_sa, acc = _classifiers(src, tgt, s_norm, cfg, spec, g, show, dtype)
    dr = delta_r(c_sas, c_sa, src, s_norm, cfg.clip)
    r_src = src.r + cfg.eta * dr
    S, A = spec.state_dim, spec.action_dim
    q1, q2 = relu_mlp(S + A, cfg.hidden, cfg.depth, 1), relu_mlp(S + A, cfg.hidden, cfg.depth, 1)
    q1t, q2t = relu_mlp(S + A, cfg.hidden, cfg.depth, 1), relu_mlp(S + A, cfg.hidden, cfg.depth, 1)
    q1t.load_state_dict(q1.state_dict())
    q2t.load_state_dict(q2.state_dict())
    v = relu_mlp(S, cfg.hidden, cfg.depth, 1)
    pi = relu_mlp(S, cfg.hidden, cfg.depth, A)
    opt_q = adam(list(q1.parameters()) + list(q2.parameters()), cfg.lr, cfg.fused_adam)
    opt_v = adam(v.parameters(), cfg.lr, cfg.fused_adam)
    opt_pi = adam(pi.parameters(), cfg.lr, cfg.fused_adam)

    def out(net, x):               # a network's output in float32 (its products in ``dtype``)
        with autocast(dtype):
            return net(x).float()

    q_params = [(list(q1.parameters()), list(q1t.parameters())), (list(q2.parameters()), list(q2t.parameters()))]
    half = cfg.batch // 2
    bar = progress_bar(cfg.steps, "dara iql", show)
    log = {"q": [], "v": [], "pi": []}
    for it in range(cfg.steps):
        i = torch.randint(len(src), (half,), generator=g)
        j = torch.randint(len(tgt), (half,), generator=g)
        s = s_norm(torch.cat([src.s[i], tgt.s[j]]))
        a = torch.cat([src.a[i], tgt.a[j]])
        s2 = s_norm(torch.cat([src.s2[i], tgt.s2[j]]))
        r = torch.cat([r_src[i], tgt.r[j]])
        sa = torch.cat([s, a], -1)
        with torch.no_grad():
            qt = torch.min(out(q1t, sa), out(q2t, sa)).squeeze(-1)
        # V: expectile regression toward the target Q
        diff = qt - out(v, s).squeeze(-1)
        w = torch.where(diff > 0, cfg.expectile, 1 - cfg.expectile)
        loss_v = (w * diff ** 2).mean()
        opt_v.zero_grad()
        loss_v.backward()
        opt_v.step()
        # Q: one-step backup through V (no terminations: the worlds never end an episode early)
        with torch.no_grad():
            y = r + cfg.gamma * out(v, s2).squeeze(-1)
        loss_q = ((out(q1, sa).squeeze(-1) - y) ** 2).mean() + ((out(q2, sa).squeeze(-1) - y) ** 2).mean()
        opt_q.zero_grad()
        loss_q.backward()
        opt_q.step()
        # policy: advantage-weighted regression
        with torch.no_grad():
            adv = qt - out(v, s).squeeze(-1)
            wt = torch.exp(cfg.temperature * adv).clamp(max=cfg.max_weight)
        loss_pi = (wt * ((torch.tanh(out(pi, s)) - a) ** 2).sum(-1)).mean()
        opt_pi.zero_grad()
        loss_pi.backward()
        opt_pi.step()
        with torch.no_grad():                # Polyak averaging of the target Qs
            for ps, pts in q_params:
                torch._foreach_mul_(pts, 1 - cfg.tau)
                torch._foreach_add_(pts, torch._foreach_mul(ps, cfg.tau))
        if it % 200 == 0:
            log["q"].append(loss_q.item())
            log["v"].append(loss_v.item())
            log["pi"].append(loss_pi.item())
            bar.set_postfix(q=f"{log['q'][-1]:.3f}", v=f"{v(s).mean().item():.2f}")
        bar.update(1)
    bar.close()
    with torch.no_grad():
        v_start = float(v(s_norm(src.s[:1])).squeeze())
    stats = {"seconds": round(time.perf_counter() - t0, 1), "cpu_seconds": round(time.process_time() - c0, 1),
             "classifier_accuracy_sas": acc,
             "delta_r_mean": float(dr.mean()), "delta_r_std": float(dr.std()),
             "delta_r_clipped_share": float((dr.abs() >= cfg.clip).float().mean()),
             "final_q_loss": log["q"][-1] if log["q"] else None, "v_first_state": v_start,
             "source_transitions": len(src), "target_transitions": len(tgt),
             "target_dataset": target.meta.get("dataset_id"), "target_variant": target.meta.get("variant")}
    tensors = {"policy": {**art.prefixed("model", pi.state_dict()), **s_norm.state_dict("norm.state")},
               "critic": {**art.prefixed("q1", q1.state_dict()), **art.prefixed("q2", q2.state_dict()),
                          **art.prefixed("v", v.state_dict())},
               "classifiers": {**art.prefixed("sas", c_sas.state_dict()), **art.prefixed("sa", c_sa.state_dict())}}
    art.write_method_artifacts(args.out, "dara", spec, {"dara": cfg.to_dict()}, tensors, stats, data.meta, args.seed,
                               {"target_dataset_id": target.meta.get("dataset_id"),
                                "target_dataset_sha256": target.meta.get("content_sha256"),
                                "target": target.meta.get("variant")})
    return {"out": str(args.out), "method": "dara", **stats}
