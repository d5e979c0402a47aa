#!/usr/bin/env bash
# Train every baseline of the paper's comparison for one world, into ROOT/<env>/<method>[/<target>]
# (the layout 'sim-client eval --methods all --artifacts-root ROOT' reads):
#
#   benchmarks/train_baselines.sh [ENV=maze2d] [DATA=data/ENV] [ROOT=artifacts/baselines] [PART=all]
#
# Source data is collected if DATA is missing; per target it writes the scripted expert's
# action-labelled data (20 episodes; BC_ta and DARA) and the built-in observation-only demo
# (Diffuser_t). Runs under nice with one torch thread per job (the machine is shared).
# PART splits the work into two independent lanes that can run side by side on two cores
# (benchmarks/table1.sh does): 'diffusers' (diffuser, then diffuser_t per target) and 'others'
# (bc, then per target the expert data, bc_ta and dara); 'all' runs both, one after the other.
# A folder (or data set, demo) that is already there is kept; FORCE=1 trains everything again.
set -euo pipefail
ENV=${1:-maze2d}
DATA=${2:-data/$ENV}
ROOT=${3:-artifacts/baselines}
PART=${4:-all}
EPISODES=${EXPERT_EPISODES:-20}
N="nice -n 10"
need() {           # need PATH: true when PATH has to be made (no manifest/data set/demo there, or FORCE=1)
  if [ "${FORCE:-0}" = 1 ] || [ ! -e "$1" ]; then return 0; fi
  echo "have $1"; return 1
}
case "$PART" in all|diffusers|others) ;; *) echo "PART must be all, diffusers or others, got '$PART'" >&2; exit 2;; esac
[ -f "$DATA/mstt_dataset.json" ] || $N sim-client collect --env "$ENV" --out "$DATA" --quiet
TARGETS=$(python -c "from sim_client.worlds import get_world; print(' '.join(get_world('$ENV').targets))")
if [ "$PART" != others ]; then
  need "$ROOT/$ENV/diffuser/manifest.json" && $N mstt-train --method diffuser --env "$ENV" --data "$DATA" --out "$ROOT/$ENV/diffuser" --quiet
  for T in $TARGETS; do
    need "${DATA}_demo_$T.csv" && $N sim-client demo --env "$ENV" --target "$T" --out "${DATA}_demo_$T.csv"
    need "$ROOT/$ENV/diffuser_t/$T/manifest.json" && $N mstt-train --method diffuser_t --env "$ENV" --data "$DATA" --demo "${DATA}_demo_$T.csv" --target "$T" \
        --init "$ROOT/$ENV/diffuser" --out "$ROOT/$ENV/diffuser_t/$T" --quiet
  done
fi
if [ "$PART" != diffusers ]; then
  need "$ROOT/$ENV/bc/manifest.json" && $N mstt-train --method bc --env "$ENV" --data "$DATA" --out "$ROOT/$ENV/bc" --quiet
  for T in $TARGETS; do
    need "${DATA}_expert_$T/mstt_dataset.json" && $N sim-client collect --env "$ENV" --expert --variant "$T" --episodes "$EPISODES" --out "${DATA}_expert_$T" --quiet
    need "$ROOT/$ENV/bc_ta/$T/manifest.json" && $N mstt-train --method bc_ta --env "$ENV" --data "$DATA" --target-data "${DATA}_expert_$T" \
        --init "$ROOT/$ENV/bc" --out "$ROOT/$ENV/bc_ta/$T" --quiet
    need "$ROOT/$ENV/dara/$T/manifest.json" && $N mstt-train --method dara --env "$ENV" --data "$DATA" --target-data "${DATA}_expert_$T" \
        --out "$ROOT/$ENV/dara/$T" --quiet
  done
fi
echo "done ($PART): sim-client eval --env $ENV --in-process --methods all --artifacts-root $ROOT --episodes 100 --json runs/table_$ENV.json"
