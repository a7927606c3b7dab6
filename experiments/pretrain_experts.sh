#!/usr/bin/env bash
# SAC and QSM experts on Square30 (30 ORCA pedestrians, holonomic robot), seeds 0 1 2: the data
# sources of the paper's multi-seed base diffusion policy (paper Sec. V-A, 3 seeds per algorithm).
#
#   bash experiments/pretrain_experts.sh          # start (or resume) all 6 runs in the background
#   bash experiments/pretrain_experts.sh status   # one line per run
#   bash experiments/pretrain_experts.sh stop     # SIGTERM: every run checkpoints and exits (143)
#
# Runs go to runs/experts/<algo>_s<seed> (gitignored), at most 3 at a time (OMP_NUM_THREADS=1 each),
# under nohup; each run checkpoints every 5 min and is resumed (--resume) by rerunning this script,
# bit-exactly. After its training, each job evaluates its final expert on the 500 test seeds
# (runs/experts/<run>/test_eval.json); experiments/plot_experts.py then draws the curves and tables.
#
# The shipped experts (runs/experts_v3): baselines/{sac,qsm}.toml unchanged, no overrides. Two budget
# choices are in those files: the warm-up steps (learning_starts: SAC 5e3, QSM 1e4) play CrowdNav's ORCA
# demonstrator instead of uniform noise, and a progress reward 0.1 (d_goal(s) - d_goal(s')) is
# added to the replayed reward (see socnav_mj/pipeline/pretrain.py). Runs with a
# random warm-up (runs/experts, sparse reward, 8k steps) reached 0 % success; results/experts/summary.md keeps them.
# ALGOS picks the waves (QSM first: the base policy is built from it). On a quiet machine a QSM
# process does ~15 updates/s with 3 running at once on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=${ROOT:-runs/experts_v3}
STEPS=${STEPS:-60000}
ALGOS=${ALGOS:-"qsm sac"}
SEEDS=${SEEDS:-"0 1 2"}
JOBS=${JOBS:-3}
EVAL_EVERY=${EVAL_EVERY:-5000}
EVAL_EPISODES=${EVAL_EPISODES:-50}
EXTRA=${EXTRA:-}  # extra pretrain flags, e.g. EXTRA="--override init_alpha=0.01"
mkdir -p "$ROOT"

if [[ "${1:-}" == "status" ]]; then
  for d in "$ROOT"/*_s*/; do
    d=${d%/}; last=$(tail -n 1 "$d/progress.csv" 2>/dev/null | cut -d, -f1-3 || true)
    ev=$(tail -n 1 "$d/eval.csv" 2>/dev/null | cut -d, -f1,5 || true)
    done_=$([[ -f "$d/test_eval.json" ]] && echo "test-evaluated" || echo "")
    echo "$(basename "$d"): steps,episodes,updates=$last  last eval(steps,success)=$ev $done_"
  done
  exit 0
fi

if [[ "${1:-}" == "stop" ]]; then  # the driver leads its own process group (setsid below)
  if [[ -f "$ROOT/driver.pid" ]] && kill -0 "$(cat "$ROOT/driver.pid")" 2>/dev/null; then
    kill -TERM -- "-$(cat "$ROOT/driver.pid")" && echo "sent SIGTERM to process group $(cat "$ROOT/driver.pid")"
  else
    echo "no driver running"
  fi
  exit 0
fi

job() {  # one run: train (or resume) to STEPS, then the test-seed evaluation of its expert
  local algo=$1 seed=$2 dir="$ROOT/${1}_s${2}" resume=()
  [[ -f "$dir/checkpoint.pt" ]] && resume=(--resume)  # --resume needs a checkpoint to continue
  export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
  .venv/bin/socnav-mj pretrain --algo "$algo" --task Square30 --robot holonomic --seed "$seed" \
    --steps "$STEPS" --out "$dir" "${resume[@]}" --eval-every "$EVAL_EVERY" \
    --eval-episodes "$EVAL_EPISODES" --json $EXTRA \
    >> "$dir.log" 2>&1 &&
  .venv/bin/python experiments/plot_experts.py --eval-run "$dir" >> "$dir.log" 2>&1
}
export -f job
export ROOT STEPS EVAL_EVERY EVAL_EPISODES EXTRA

if [[ -f "$ROOT/driver.pid" ]] && kill -0 "$(cat "$ROOT/driver.pid")" 2>/dev/null; then
  echo "runs are already going (driver pid $(cat "$ROOT/driver.pid")); see: $0 status"; exit 1
fi
list=()
for algo in $ALGOS; do for seed in $SEEDS; do list+=("$algo $seed"); done; done
# the three QSM runs first: the base policy is built from them (and they are the slowest)
printf '%s\n' "${list[@]}" > "$ROOT/jobs.txt"
nohup setsid bash -c "xargs -P $JOBS -L 1 bash -c 'job \$0 \$1' < $ROOT/jobs.txt" \
  > "$ROOT/driver.log" 2>&1 &
echo $! > "$ROOT/driver.pid"
echo "started $(wc -l < "$ROOT/jobs.txt") runs, $JOBS at a time (driver pid $!); logs: $ROOT/*.log"
