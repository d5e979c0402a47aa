"""Where one MSTT decision spends its time, and what the sampling loop's variants cost.

    python benchmarks/bench_decision.py --env maze2d|fetch [--artifacts DIR] [--plans 300]
        [--set plan.FIELD=VALUE] [--calls 200]

1. stages: ``Planner.plan`` back to back from a state resting at the start of the world's built-in
   demo (seeds 0..N-1), with each stage timed by a wrapper: the Gaussian draws, the sampling loop, the
   decoding, the tokens, the critic, the known-reward rule, the demo-progress ranking and the rest
   (the wrappers add their own small overhead, so the stages sum to slightly more than a plain
   decision), and how many ATen operations each stage dispatches in one decision (on a CPU each
   costs a few microseconds before it computes anything).
2. sampler: the denoising loop alone at the planner's candidates and steps, with the same noise,
   in four variants alternated call by call (medians of ``--calls``, and each variant's median
   ratio to the first): the Python loop on the plain weights (the code before the TorchScript
   loop), the Python loop on prepacked weights, the TorchScript loop (what the planner runs) and,
   for comparison, the same with the other sampler (with ``plan.sampler=distilled``: the teacher's
   DDIM chain that the student learnt). The first three give the same numbers (checked here with
   ``torch.equal``). With ``--set plan.sample_dtype=int8`` the planner's loop is the int8 one and
   the float32 loop beside it gives other numbers (as it should). The prepacked variants need
   bfloat16 sampling on a CPU that runs it natively;
   elsewhere they are skipped.

The first line says where it ran: the CPU model, its ISA path (AMX / AVX-512 / AVX2, from
/proc/cpuinfo) with torch's kernel level, and the sampling dtype; the second the host's speed at
that moment (GFLOPS of float32 320 x 384 x 384 products through 12 weight matrices,
``planner_server.devices.product_gflops``).

One torch thread. The host's speed moves from run to run: compare figures from one run only.
"""
from __future__ import annotations

import argparse
import collections
import time

import numpy as np
import torch

# the clock the timings read: wall time (default) or this process's CPU time (--clock cpu)
CLOCK = [time.perf_counter]


def _start(env: str):
    """The world's built-in demo of its first target, and a state resting at the demo's start."""
    from sim_client.worlds import get_world

    world = get_world(env)
    demo = np.asarray(world.demo(world.spec.targets[0]), np.float32)
    state = np.zeros(world.spec.state_dim, np.float32)
    a, b = world.spec.skill_slice
    state[a:b] = demo[0]
    return state, demo


def stages(p, state, demo, n: int) -> tuple:
    """(ms per decision, ATen operations per decision) of each stage and of the whole decision; the
    operations are counted over one more decision (``TorchDispatchMode``: every operation torch
    dispatches, those inside TorchScript functions too)."""
    from torch.utils._python_dispatch import TorchDispatchMode

    ctx = p.encode_demo(demo)
    acc = collections.defaultdict(float)
    label = ["rest"]

    def wrap(obj, name, stage):
        f = getattr(obj, name)

        def g(*a, **k):
            label.append(stage)
            t = CLOCK[0]()
            try:
                return f(*a, **k)
            finally:
                acc[stage] += CLOCK[0]() - t
                label.pop()

        setattr(obj, name, g)

    for obj, name, stage in ((p, "_noise", "draws"), (p.sampling_model, "sample", "sampling"),
                             (p.codec, "decode", "decoding"), (p.tokenizer, "tokens", "tokens"),
                             (p.critic, "q_min_grouped", "critic"), (p, "compose_q", "known reward"),
                             (p, "_progress", "progress")):
        wrap(obj, name, stage)
    for i in range(20):
        p.plan(state, ctx, seed=i)
    acc.clear()
    t0 = CLOCK[0]()
    for i in range(n):
        p.plan(state, ctx, seed=i)
    total = (CLOCK[0]() - t0) / n * 1e3
    out = {"decision": total}
    out.update({k: v / n * 1e3 for k, v in acc.items()})
    out["rest"] = total - sum(v for k, v in out.items() if k != "decision")
    ops = collections.Counter()

    class Count(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            ops[label[-1]] += 1
            return func(*args, **(kwargs or {}))

    with Count():
        p.plan(state, ctx, seed=0)
    ops["decision"] = sum(ops.values())
    return out, dict(ops)


@torch.no_grad()
def sampler_variants(p, state, calls: int, teacher_steps: int = 0) -> dict:
    """(Under no_grad: the plain weights require grad, and the schedule's cached constants may be
    inference tensors, which autograd must not save.)"""
    from planner_server.methods.mstt.models import diffuser as dm

    d, k, n = p.sampling_model, p.sample_steps, p.config.plan.n_candidates
    own = p._net_dtype                  # what the planner samples in
    int8 = own == torch.qint8           # plan.sample_dtype=int8: the planner's loop against float32's
    low = None if int8 else own
    cond = p.obs_norm(torch.as_tensor(state)[None].repeat(n, 1))
    sampler = p.chain_sampler
    other = "ddpm" if sampler == "ddim" else "ddim"
    gen = torch.Generator().manual_seed(0)
    noise = torch.randn(d.noise_slices(k, sampler), n, d.x_dim, generator=gen)
    noise_other = torch.randn(d.noise_slices(k, other), n, d.x_dim, generator=gen)
    tembs, coefs = d._schedule(cond.device, k, sampler)
    ws, bs, packed = d._layers(low, rows=n)
    lin = [m for m in d.net if isinstance(m, torch.nn.Linear)]
    plain_w = [m.weight.detach().to(low) if low is not None else m.weight for m in lin]
    plain_b = [m.bias.detach().to(low) if low is not None else m.bias for m in lin]
    x0 = p.config.diffuser.predict == "x0"
    fs = {"python loop, plain weights": lambda: dm._chain_impl(noise[-1], cond, noise, tembs, coefs, plain_w,
                                                               plain_b, low is not None, False, x0)}
    if packed:
        fs["python loop, prepacked"] = lambda: dm._chain_impl(noise[-1], cond, noise, tembs, coefs, ws, bs,
                                                             True, True, x0)
    fs["int8 loop (planner)" if int8 else f"TorchScript loop{', prepacked' if packed else ''} (planner)"] = (
        lambda: d.sample(cond, noise=noise, net_dtype=own, steps=k, sampler=sampler))
    if d is p.diffuser:
        fs[f"the same, sampler={other}"] = lambda: d.sample(cond, noise=noise_other, net_dtype=low, steps=k,
                                                           sampler=other)
    else:                  # the distilled student: against its teacher's DDIM chain
        tk = teacher_steps or p.config.distill.teacher_steps or p.diffuser.n_steps
        fs[f"the teacher, {tk} ddim steps"] = lambda: p.diffuser.sample(cond, noise=noise[-1:], net_dtype=low,
                                                                       steps=tk, sampler="ddim")
    ref = d.sample(cond, noise=noise, net_dtype=own, steps=k, sampler=sampler)
    same = {name: bool(torch.equal(f(), ref)) for name, f in list(fs.items())[:-1]}
    for f in fs.values():
        for _ in range(10):
            f()
    ts = {name: [] for name in fs}
    for _ in range(calls):
        for name, f in fs.items():
            t = CLOCK[0]()
            f()
            ts[name].append(CLOCK[0]() - t)
    base = np.asarray(ts[next(iter(ts))])
    return {name: {"p50_ms": float(np.median(v)) * 1e3, "ratio": float(np.median(np.asarray(v) / base)),
                   "same_numbers": same.get(name)} for name, v in ts.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", required=True, help="a world with embedded MSTT artifacts (maze2d, fetch), or "
                    "any world with --artifacts")
    ap.add_argument("--artifacts", default=None, help="artifact folder (default: the embedded one)")
    ap.add_argument("--plans", type=int, default=300)
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="wall: elapsed time (default); cpu: this process's CPU time, which other jobs on a "
                         "shared machine distort less (they still share its caches)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="plan.FIELD=VALUE")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    CLOCK[0] = time.perf_counter if args.clock == "wall" else time.process_time
    from planner_server.methods import embedded_artifacts, load_planner
    from sim_client.evaluate import plan_overrides

    found = [q for q in embedded_artifacts() if q.name == args.env]
    if not args.artifacts and not found:
        ap.error(f"no embedded artifacts for {args.env!r}: give --artifacts DIR")
    path = args.artifacts or str(found[0])
    p = load_planner(path, plan_overrides=plan_overrides(args.sets) or None)
    state, demo = _start(args.env)
    info = p.info().to_dict()
    from shared.hostinfo import describe, host_info

    print(f"{args.env}: {info['n_candidates']} candidates x {info['sample_steps']} {info['sampler']} steps, "
          f"{info['sample_dtype']} sampling, one torch thread, {args.clock} clock")
    print(f"  ran on: {describe(host_info(info['sample_dtype']))}")
    from planner_server.devices import product_gflops

    print(f"  host speed now: float32 320x384x384 products (12 weights) at {product_gflops():.0f} GFLOPS (one thread)")
    st, ops = stages(p, state, demo, args.plans)
    print(f"stages ({args.plans} decisions back to back): ms per decision, ATen operations per decision")
    for k, v in st.items():
        print(f"  {k:14s} {v:7.3f}  {ops.get(k, 0):5d}")
    print(f"sampling loop variants ({args.calls} calls each, alternated):")
    for name, r in sampler_variants(p, state, args.calls).items():
        same = "" if r["same_numbers"] is None else ("  same numbers" if r["same_numbers"] else "  DIFFERENT numbers")
        print(f"  {name:44s} {r['p50_ms']:7.3f} ms  x{r['ratio']:.3f}{same}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
