#!/usr/bin/env bash
# The paper's comparison table for one world as one command, from nothing: source data, every
# baseline (benchmarks/train_baselines.sh, its two lanes side by side), then EPISODES episodes per
# target and method (the six methods of the world's table; MSTT from the embedded artifacts):
#
#   benchmarks/table1.sh [ENV=maze2d] [WORK=runs/table_ENV] [EPISODES=100]     # fetch: Table 2
#
# Each phase is timed with /usr/bin/time (wall, user, sys) into WORK/times.txt; the table is
# printed and written to WORK/table.json. Episodes run in WORKERS processes (default 2).
# What is already in WORK is kept (not collected or trained again): delete WORK to time the run
# from scratch.
set -euo pipefail
ENV=${1:-maze2d}
WORK=${2:-runs/table_$ENV}
EPISODES=${3:-100}
WORKERS=${WORKERS:-2}
HERE=$(cd "$(dirname "$0")" && pwd)
DATA=$WORK/data/$ENV
ROOT=$WORK/artifacts
mkdir -p "$WORK"
TIMES=$WORK/times.txt
: > "$TIMES"
timed() {          # timed NAME CMD...: run CMD, append "NAME: wall, user, sys" to the times file
  local name=$1; shift
  /usr/bin/time -a -o "$TIMES" -f "$name: %e s wall, %U s user, %S s sys" "$@"
}
START=$(date +%s)
[ -f "$DATA/mstt_dataset.json" ] || timed collect nice -n 10 sim-client collect --env "$ENV" --out "$DATA" --quiet
# the two training lanes side by side (one torch thread each); each keeps what is already there
timed train_diffusers "$HERE/train_baselines.sh" "$ENV" "$DATA" "$ROOT" diffusers > "$WORK/train_diffusers.log" 2>&1 &
LANE_D=$!
timed train_others "$HERE/train_baselines.sh" "$ENV" "$DATA" "$ROOT" others > "$WORK/train_others.log" 2>&1 &
LANE_O=$!
FAIL=0
wait "$LANE_D" || { echo "training diffuser/diffuser_t failed: see $WORK/train_diffusers.log" >&2; FAIL=1; }
wait "$LANE_O" || { echo "training bc/bc_ta/dara failed: see $WORK/train_others.log" >&2; FAIL=1; }
[ "$FAIL" = 0 ] || exit 1
timed eval sim-client eval --env "$ENV" --in-process --methods all --artifacts-root "$ROOT" --episodes "$EPISODES" \
    --workers "$WORKERS" --png-dir "" --json "$WORK/table.json" --quiet | tee "$WORK/table.txt"
echo "total: $(( $(date +%s) - START )) s wall" >> "$TIMES"
cat "$TIMES"
