"""Training-step speed of the baselines' Diffuser U-Net on one thread, in process CPU time
(``time.process_time``: comparable on a shared machine, where wall clock is not).

    python benchmarks/bench_diffuser_train.py                         # the Maze2D sizes
    python benchmarks/bench_diffuser_train.py --batch 64 --variants float32:fused,bfloat16:fused
    python benchmarks/bench_diffuser_train.py --dim-mults 1,2,2

Each variant is DTYPE:ADAM (DTYPE float32 | bfloat16: CPU autocast as ``diffuser.train_dtype``;
ADAM plain | fused as ``diffuser.fused_adam``); the step is ``GaussianDiffusion.loss`` + backward +
Adam on random [-1, 1] windows, as in ``train_diffuser``.
"""
from __future__ import annotations

import argparse
import time

import torch

from planner_server.components import training
from planner_server.components.unet import GaussianDiffusion, TemporalUnet


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--knots", type=int, default=32)
    p.add_argument("--action-dim", type=int, default=2)
    p.add_argument("--state-dim", type=int, default=4)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--dim", type=int, default=32)
    p.add_argument("--dim-mults", default="1,2,4")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--variants", default="float32:plain,bfloat16:plain,float32:fused,bfloat16:fused")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    mults = tuple(int(m) for m in args.dim_mults.split(","))
    a, c = args.action_dim, args.action_dim + args.state_dim
    for variant in args.variants.split(","):
        dtype_name, _, opt_name = variant.partition(":")
        torch.manual_seed(0)
        model = GaussianDiffusion(TemporalUnet(args.knots, c, args.dim, mults), a, 64)
        opt = training.adam(model.parameters(), 5e-4, opt_name == "fused")
        dtype = training.train_dtype(dtype_name, "dtype")
        x0 = torch.rand(args.batch, args.knots, c) * 2 - 1
        cond = {0: x0[:, 0, a:], args.knots - 1: x0[:, -1, a:]}

        def step():
            with training.autocast(dtype):
                loss = model.loss(x0, cond)
            opt.zero_grad()
            loss.backward()
            opt.step()
            return float(loss.detach())

        for _ in range(5):
            step()
        t = time.process_time()
        for _ in range(args.steps):
            loss = step()
        dt = time.process_time() - t
        print(f"{variant:16s} batch {args.batch} dims {args.dim}x{mults}: {args.steps / dt:6.1f} steps/s "
              f"({args.steps * args.batch / dt:7.0f} windows/s) CPU, loss {loss:.3f}", flush=True)


if __name__ == "__main__":
    main()
