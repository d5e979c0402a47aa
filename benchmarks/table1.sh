#!/usr/bin/env bash
# The paper's comparison table for one world as one command, from nothing: `mstt-sweep tables`
# (sim_client/sweep.py) collects the source data, the expert data and demos, trains every method of
# the world's table (MSTT and the baselines) for each training seed as Ray tasks, evaluates EPISODES
# episodes per target, method and seed, and prints mean ± 95 % CI over the seeds beside the paper:
#
#   benchmarks/table1.sh [ENV=maze2d] [WORK=runs/table_ENV] [EPISODES=100]     # fetch: Table 2
#   SEEDS=0,1,2 RAY=auto benchmarks/table1.sh maze2d                            # three seeds, on a cluster
#
# SEEDS: training seeds (default 0); RAY: where the jobs run (default: a Ray instance started here).
# What is already in WORK is kept (an interrupted run resumes); delete WORK to time it from scratch.
# Every job's wall and CPU seconds go to WORK/jobs.json, the logs to WORK/logs, the table to
# WORK/table.{txt,json}; the whole run's wall, user and sys to WORK/times.txt.
set -euo pipefail
ENV=${1:-maze2d}
WORK=${2:-runs/table_$ENV}
EPISODES=${3:-100}
mkdir -p "$WORK"
/usr/bin/time -a -o "$WORK/times.txt" -f "sweep: %e s wall, %U s user, %S s sys" \
    nice -n 10 mstt-sweep tables --env "$ENV" --seeds "${SEEDS:-0}" --work "$WORK" --episodes "$EPISODES" \
    --ray "${RAY:-local}"
tail -1 "$WORK/times.txt"
