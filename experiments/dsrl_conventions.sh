#!/usr/bin/env bash
# DSRL adaptation of the shipped base on the paper's four online-learning tasks, mecanum rover, 3 seeds:
# Corridor5KeepRight, Corridor5KeepLeft, Corridor5Area (social conventions) and Circle15 (performance),
# then the protocol analysis into results/dsrl/ (curves.png, trajectories.png, summary.{json,md}).
#
#   bash experiments/dsrl_conventions.sh            # the paper's protocol: 5000 episodes x 3 seeds x 4 tasks
#   EPISODES=150 WINDOW=50 JOBS=2 bash experiments/dsrl_conventions.sh   # what fits a ~40 min budget here
#   bash experiments/dsrl_conventions.sh status     # how far every run got
#   bash experiments/dsrl_conventions.sh analyse    # (re)write results/dsrl from whatever is logged
#
# A run with a checkpoint is continued with `socnav-mj adapt ... --resume` (checkpoints every 5 min,
# exact resume), so rerunning the script continues interrupted runs; raising EPISODES extends finished
# ones. A seed folder with logs but no checkpoint (killed in its first minutes) is refused, not
# overwritten: delete it to start that seed again. Runs go to runs/dsrl/<task>/
# (gitignored); each seed is its own process (OMP_NUM_THREADS=1), at most JOBS at a time.
#
# Budget (benchmarks/results/dsrl.json, this 2-core machine, shared): a learning-phase Corridor5 episode
# costs ~1-1.5 s on one core (UTD 1 at ~20-30 DSRL updates/s x ~30-40 steps, plus ~2.5 ms per mecanum
# step and the paired base episode), so 5000 episodes ~ 2 h per run and the full 12-run protocol ~ 12 h
# on 2 free cores. In ~35 min on 1 core about 1500-2000 episodes fit in total, i.e. ~150 per run.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=${ROOT:-runs/dsrl}
OUT=${OUT:-results/dsrl}
EPISODES=${EPISODES:-5000}
WINDOW=${WINDOW:-100}
SEEDS=${SEEDS:-"0 1 2"}
TASKS=${TASKS:-"Corridor5KeepRight Corridor5KeepLeft Corridor5Area Circle15"}
JOBS=${JOBS:-2}
BASE=${BASE:-assets/policies/base_qsm_multiseed.pt}
EXTRA=${EXTRA:-}            # e.g. EXTRA="--set learning_starts=300" for short budgets
PY=${PY:-.venv/bin/python}

if [[ "${1:-}" == "status" ]]; then
  for t in $TASKS; do for s in $SEEDS; do
    f="$ROOT/$t/seed_$s/episodes.csv"
    n=$([[ -f $f ]] && echo $(( $(wc -l < "$f") - 1 )) || echo 0)
    echo "$t seed $s: $n/$EPISODES episodes"
  done; done
  exit 0
fi
analyse() { "$PY" experiments/dsrl_analyse.py --runs "$ROOT" --out "$OUT" --window "$WINDOW"; }
if [[ "${1:-}" == "analyse" ]]; then analyse; exit 0; fi

[[ -f "$BASE" ]] || { echo "missing base policy $BASE; build it with: socnav-mj build-base --algo qsm --seeds 0 1 2 --out runs/base_qsm --export $BASE" >&2; exit 2; }
mkdir -p "$ROOT"
job() {  # task seed
  mkdir -p "$ROOT/$1"
  local resume=()
  [[ -f "$ROOT/$1/seed_$2/checkpoint.pt" ]] && resume=(--resume)
  OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 "$PY" -m socnav_mj.pipeline.adapt --task "$1" --method dsrl \
    --base "$BASE" --robot mecanum --episodes "$EPISODES" --seeds "$2" --out "$ROOT/$1" "${resume[@]}" \
    --window "$WINDOW" --traj-window "$WINDOW" --no-progress --json $EXTRA >> "$ROOT/$1/seed_$2.log" 2>&1
}
export -f job
export ROOT EPISODES WINDOW BASE EXTRA PY
# seeds outermost, so a cut-short budget still has every task at the same number of seeds
for s in $SEEDS; do for t in $TASKS; do echo "$t $s"; done; done |
  xargs -P "$JOBS" -L 1 bash -c 'job "$0" "$1"'
analyse
