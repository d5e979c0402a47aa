#!/usr/bin/env bash
# Train Table 3's baselines (VisualNav) into ROOT/visualnav/<method>[/<target>], the layout
# 'sim-client eval --env visualnav --in-process --methods all --artifacts-root ROOT' reads
# (MSTT's row is the embedded artifact):
#
#   benchmarks/train_table3.sh [DATA=data/visualnav] [ROOT=artifacts/baselines]
#
# Source data (5,000 steps) is collected if DATA is missing; Diffuser reuses the embedded MSTT
# artifact's frame encoder when it was trained on the same data (same content hash), else trains
# its own; Diffuser_t is fine-tuned on the built-in Target demo. One torch thread per job, nice.
set -euo pipefail
DATA=${1:-data/visualnav}
ROOT=${2:-artifacts/baselines}
N="nice -n 10"
[ -f "$DATA/mstt_dataset.json" ] || $N sim-client collect --env visualnav --steps 5000 --out "$DATA" --quiet
EMB=$(python -c "from planner_server.methods import embedded_artifacts as e; print(next(str(p) for p in e() if p.name == 'visualnav'))")
ENC=()
if python - "$DATA" "$EMB" <<'PY'
import json, sys
d = json.load(open(f"{sys.argv[1]}/mstt_dataset.json")).get("content_sha256")
m = json.load(open(f"{sys.argv[2]}/manifest.json")).get("dataset_sha256")
sys.exit(0 if d and d == m else 1)
PY
then ENC=(--encoder "$EMB"); fi
$N mstt-train --method id_visual --data "$DATA" --out "$ROOT/visualnav/id_visual" --quiet
$N mstt-train --method diffuser_visual --data "$DATA" --out "$ROOT/visualnav/diffuser_visual" "${ENC[@]}" --quiet
$N sim-client demo --env visualnav --target Target --out "${DATA}_demo_Target.npy"
$N mstt-train --method diffuser_t_visual --data "$DATA" --demo "${DATA}_demo_Target.npy" --target Target \
    --init "$ROOT/visualnav/diffuser_visual" --out "$ROOT/visualnav/diffuser_t_visual/Target" --quiet
echo "done: sim-client eval --env visualnav --in-process --methods all --artifacts-root $ROOT --episodes 100 --json runs/table3.json"
