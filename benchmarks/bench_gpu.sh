#!/usr/bin/env bash
# The GPU path, measured: training throughput, and plan latency / throughput at 1, 16 and 256
# candidates per state, on the CPU and on the GPU in one run (same machine, same artifacts).
#
#   bash benchmarks/bench_gpu.sh                 # DEVICE=cuda, results in runs/bench_gpu/
#   DEVICE=cpu bash benchmarks/bench_gpu.sh      # the CPU half only
#   OUT=/tmp/g STEPS=200000 bash benchmarks/bench_gpu.sh
#   TRAIN=0 DEVICE=cpu bash benchmarks/bench_gpu.sh   # plan figures only (a smoke test on any machine)
#
# Needs: the project installed (.venv) and, for DEVICE=cuda, a CUDA build of torch; without a CUDA
# device the cuda half is reported as skipped, never faked. Plan figures come for both
# plan.sample_dtype settings (float32, bfloat16).
# Nothing here downloads anything. Writes OUT/results.json and prints a table.
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
py="${PYTHON:-$here/.venv/bin/python}"
[ -x "$py" ] || py=python3
DEVICE="${DEVICE:-cuda}"
OUT="${OUT:-$here/runs/bench_gpu}"
STEPS="${STEPS:-100000}"          # dataset size for the training run
ENV_NAME="${ENV_NAME:-maze2d}"
TRAIN="${TRAIN:-1}"               # 0: skip the training part
mkdir -p "$OUT"
cd "$here"

echo "== machine"
"$py" - <<'PY'
import torch, platform, os
print(f"python {platform.python_version()}  torch {torch.__version__}  cpus {os.cpu_count()}  "
      f"cuda {torch.cuda.is_available()} {torch.cuda.get_device_name(0) if torch.cuda.is_available() else ''}")
PY

[ "$TRAIN" = 0 ] || {
echo "== training throughput ($ENV_NAME, $STEPS dataset steps)"
"$py" -m sim_client.cli collect --env "$ENV_NAME" --steps "$STEPS" --seed 0 --out "$OUT/data" --quiet
for dev in $(printf '%s\n' cpu "$DEVICE" | awk '!seen[$0]++'); do
  if [ "$dev" = cuda ] && ! "$py" -c "import torch, sys; sys.exit(not torch.cuda.is_available())"; then
    echo "  torch sees no CUDA device: training on cuda skipped"
  else
    start=$(date +%s.%N)
    "$py" -m planner_server.train_cli --env "$ENV_NAME" --data "$OUT/data" --out "$OUT/art_$dev" \
      --device "$dev" --quiet
    end=$(date +%s.%N)
    "$py" - "$OUT" "$dev" "$start" "$end" <<'PY'
import json, sys
from pathlib import Path
out, dev, t0, t1 = Path(sys.argv[1]), sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
cfg = json.loads((out / f"art_{dev}" / "config.json").read_text())
mc = cfg.get("mstt", cfg)
steps = sum(int(mc.get(k, {}).get("steps", 0)) for k in ("tokenizer", "diffuser", "critic"))
res = {"device": dev, "wall_s": t1 - t0, "optimizer_steps": steps, "steps_per_s": steps / (t1 - t0)}
(out / f"train_{dev}.json").write_text(json.dumps(res, indent=1))
print(f"  train on {dev}: {res['wall_s']:.1f} s for {steps} optimizer steps ({res['steps_per_s']:.1f} steps/s)")
PY
  fi
done
}

echo "== plan latency and throughput (embedded $ENV_NAME artifacts, loaded on each device)"
"$py" - "$OUT" "$DEVICE" "$ENV_NAME" <<'PY'
import json, sys, time
from pathlib import Path
import numpy as np
import torch

torch.set_num_threads(1)
out, device, env = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
from planner_server.methods import embedded_artifacts, load_planner
from sim_client.demos import builtin_demo
from sim_client.worlds import get_world

path = [p for p in embedded_artifacts() if p.name == env][0]
spec = get_world(env).spec
results = []
for dev in dict.fromkeys(["cpu", device]):
    if dev == "cuda" and not torch.cuda.is_available():
        print("  torch sees no CUDA device: cuda skipped")
        continue
    for dtype in ("float32", "bfloat16"):        # plan.sample_dtype: the diffuser network's precision
        p = load_planner(path, plan_overrides={"sample_dtype": dtype}, device=dev)
        demo = builtin_demo(env, spec.targets[0], seed=0)
        mask = p.infer_mask(demo)
        rng = np.random.default_rng(0)
        lo, hi = np.asarray(spec.bounds_low), np.asarray(spec.bounds_high)
        for nc in (1, 16, 256):
            for B in (1, 16):
                states = np.zeros((B, spec.state_dim), np.float32)
                a, b = spec.skill_slice
                states[:, a:b] = lo + (hi - lo) * rng.uniform(0.2, 0.8, size=(B, b - a))
                masks = np.repeat(mask[None], B, axis=0)
                for _ in range(3):
                    p.plan_batch(states, masks, seeds=list(range(B)), n_candidates=nc)
                ts = []
                t_end = time.perf_counter() + 3.0
                k = 0
                while time.perf_counter() < t_end or len(ts) < 10:
                    t0 = time.perf_counter()
                    p.plan_batch(states, masks, seeds=[k * B + i for i in range(B)], n_candidates=nc)
                    if dev == "cuda":
                        torch.cuda.synchronize()
                    ts.append((time.perf_counter() - t0) * 1e3)
                    k += 1
                ts = np.asarray(ts)
                r = {"device": dev, "sample_dtype": dtype, "n_candidates": nc, "batch_states": B,
                     "p50_ms": float(np.median(ts)), "p99_ms": float(np.percentile(ts, 99)),
                     "decisions_per_s": B * 1e3 / float(np.mean(ts))}
                results.append(r)
                print(f"  {dev:>4} {dtype:>8}  candidates {nc:>3}  states/batch {B:>2}:  p50 {r['p50_ms']:8.2f} ms  "
                      f"p99 {r['p99_ms']:8.2f} ms  {r['decisions_per_s']:9.1f} decisions/s")
(out / "plan.json").write_text(json.dumps(results, indent=1))
PY

"$py" - "$OUT" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
res = {"train": [json.loads(p.read_text()) for p in sorted(out.glob("train_*.json"))],
       "plan": json.loads((out / "plan.json").read_text()) if (out / "plan.json").is_file() else []}
(out / "results.json").write_text(json.dumps(res, indent=1))
print(f"== results in {out / 'results.json'}")
PY
