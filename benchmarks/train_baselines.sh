#!/usr/bin/env bash
# Train every baseline of the paper's comparison for one world, into ROOT/<env>/<method>[/<target>]
# (the layout 'sim-client eval --methods all --artifacts-root ROOT' reads):
#
#   benchmarks/train_baselines.sh [ENV=maze2d] [DATA=data/ENV] [ROOT=artifacts/baselines]
#
# Source data is collected if DATA is missing; per target it writes the scripted expert's
# action-labelled data (20 episodes; BC_ta and DARA) and the built-in observation-only demo
# (Diffuser_t). Runs under nice with one torch thread per job (the machine is shared).
set -euo pipefail
ENV=${1:-maze2d}
DATA=${2:-data/$ENV}
ROOT=${3:-artifacts/baselines}
EPISODES=${EXPERT_EPISODES:-20}
N="nice -n 10"
[ -f "$DATA/mstt_dataset.json" ] || $N sim-client collect --env "$ENV" --out "$DATA" --quiet
TARGETS=$(python -c "from sim_client.worlds import get_world; print(' '.join(get_world('$ENV').targets))")
$N mstt-train --method bc --env "$ENV" --data "$DATA" --out "$ROOT/$ENV/bc" --quiet
$N mstt-train --method diffuser --env "$ENV" --data "$DATA" --out "$ROOT/$ENV/diffuser" --quiet
for T in $TARGETS; do
  $N sim-client collect --env "$ENV" --expert --variant "$T" --episodes "$EPISODES" --out "${DATA}_expert_$T" --quiet
  $N sim-client demo --env "$ENV" --target "$T" --out "${DATA}_demo_$T.csv"
  $N mstt-train --method bc_ta --env "$ENV" --data "$DATA" --target-data "${DATA}_expert_$T" \
      --init "$ROOT/$ENV/bc" --out "$ROOT/$ENV/bc_ta/$T" --quiet
  $N mstt-train --method diffuser_t --env "$ENV" --data "$DATA" --demo "${DATA}_demo_$T.csv" --target "$T" \
      --init "$ROOT/$ENV/diffuser" --out "$ROOT/$ENV/diffuser_t/$T" --quiet
  $N mstt-train --method dara --env "$ENV" --data "$DATA" --target-data "${DATA}_expert_$T" \
      --out "$ROOT/$ENV/dara/$T" --quiet
done
echo "done: sim-client eval --env $ENV --in-process --methods all --artifacts-root $ROOT --episodes 100 --json runs/table_$ENV.json"
