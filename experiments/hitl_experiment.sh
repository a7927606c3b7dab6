#!/usr/bin/env bash
# The paper's HITL experiment (Sec. VI, Fig. real_compare) against the stand-in base over DDS on loopback:
# DSRL and Policy Decorator on Corridor5KeepLeft and Corridor5KeepRight, 500 episodes each, updates after
# every episode (baselines/hitl.toml [experiment]), then the figure and tables in windows of 50.
#
#   bash experiments/hitl_experiment.sh             # start or continue every run, then analyse
#   EPISODES=100 bash experiments/hitl_experiment.sh   # a shorter budget (an extension continues it)
#   bash experiments/hitl_experiment.sh status      # episodes done per run
#   bash experiments/hitl_experiment.sh analyse     # figure and tables from the logs so far
#
# Two processes: `socnav-mj hitl standin` (the MuJoCo rover, `hitl_base`, at --time-scale SCALE) and one
# `socnav-mj hitl adapt` at a time on the same DDS domain. Each run checkpoints after every episode; a
# rerun resumes it (`--resume`), and a fault of the link (an overrun on a loaded machine) voids that
# episode, which is rerun (`--max-faults`). The stand-in serves the runs one after another: every episode
# starts with the robot driving itself back to the start pose, as on a real base. Logs are copied to
# OUT/logs/<task>/<method>_seed_0[_base]_episodes.csv and analysed by experiments/compare_from_logs.py
# (Fig. real_compare) and experiments/hitl_traj_compare.py (Fig. real_traj_compare).
# Runs go side by side when each pipeline has its own stand-in on its own DDS domain, e.g.
#   METHODS=dsrl DOMAIN=42 bash experiments/hitl_experiment.sh &
#   METHODS=policy_decorator DOMAIN=43 bash experiments/hitl_experiment.sh &
# Cost on one free core per process: 500 episode pairs are ~1 h of link time at x10, plus the updates.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=${ROOT:-runs/hitl_experiment}
OUT=${OUT:-results/hitl/real_compare}
EPISODES=${EPISODES:-500}
WINDOW=${WINDOW:-50}             # the paper's windows of 50
SCALE=${SCALE:-10}
DOMAIN=${DOMAIN:-42}
METHODS=${METHODS:-"dsrl policy_decorator"}
TASKS=${TASKS:-"Corridor5KeepLeft-v0 Corridor5KeepRight-v0"}
PY=${PY:-.venv/bin/python}
export OMP_NUM_THREADS=1

episodes_done() {  # run folder -> training episodes logged
  local f="$1/seed_0/episodes.csv"
  [[ -f $f ]] && echo $(( $(wc -l < "$f") - 1 )) || echo 0
}

analyse() {  # the tasks on which every method has a window's worth, over their common budget
  local src=() n t m task_min done_min=""
  for t in $TASKS; do
    task_min=$(for m in $METHODS; do episodes_done "$ROOT/$m/$t"; done | sort -n | head -1)
    if [[ $task_min -lt $WINDOW ]]; then
      echo "analyse: $t left out ($task_min episodes in its shortest run, fewer than a window of $WINDOW)"
      continue
    fi
    [[ -z $done_min || $task_min -lt $done_min ]] && done_min=$task_min
    mkdir -p "$OUT/logs/$t"
    for m in $METHODS; do
      cp "$ROOT/$m/$t/seed_0/episodes.csv" "$OUT/logs/$t/${m}_seed_0_episodes.csv"
      cp "$ROOT/$m/$t/seed_0/base_episodes.csv" "$OUT/logs/$t/${m}_seed_0_base_episodes.csv"
      for f in link_timing.json faults.jsonl; do
        [[ -f $ROOT/$m/$t/seed_0/$f ]] && cp "$ROOT/$m/$t/seed_0/$f" "$OUT/logs/$t/${m}_seed_0_$f"
      done
      src+=(--source "$m/$t:0=$OUT/logs/$t/${m}_")
    done
  done
  [[ -n $done_min ]] || { echo "analyse: no task has a window of $WINDOW episodes for every method yet"; return 1; }
  "$PY" experiments/compare_from_logs.py --figure real_compare --seeds 0 --window "$WINDOW" \
    --episodes "$(( done_min < EPISODES ? done_min : EPISODES ))" --out "$OUT" "${src[@]}"
  # Fig. real_traj_compare from the last 100 episodes' trajectories, once DSRL runs have them
  "$PY" experiments/hitl_traj_compare.py "$ROOT" "$OUT" || echo "analyse: no real_traj_compare yet"
}

case "${1:-run}" in
  status)
    for t in $TASKS; do for m in $METHODS; do echo "$m $t: $(episodes_done "$ROOT/$m/$t")/$EPISODES"; done; done
    exit 0 ;;
  analyse) analyse && "$PY" experiments/hitl_findings.py "$OUT"; exit $? ;;
  run) ;;
  *) echo "usage: $0 [run|status|analyse]" >&2; exit 2 ;;
esac

mkdir -p "$ROOT"
STANDIN_LOG="$ROOT/standin_domain_$DOMAIN.log"
"$PY" -m socnav_mj.cli hitl standin --time-scale "$SCALE" --domain-id "$DOMAIN" > "$STANDIN_LOG" 2>&1 &
STANDIN=$!
trap 'kill -INT $STANDIN 2>/dev/null; wait $STANDIN 2>/dev/null || true' EXIT
for _ in $(seq 100); do grep -q ready "$STANDIN_LOG" && break; sleep 0.2; done
grep -q ready "$STANDIN_LOG" || { cat "$STANDIN_LOG"; echo "the stand-in did not start" >&2; exit 1; }

for t in $TASKS; do for m in $METHODS; do
  run="$ROOT/$m/$t"
  [[ $(episodes_done "$run") -ge $EPISODES ]] && continue
  resume=(); [[ -f $run/seed_0/checkpoint.pt ]] && resume=(--resume)
  echo "== $m on $t: $(episodes_done "$run") -> $EPISODES episodes"
  "$PY" -m socnav_mj.cli hitl adapt --link dds --domain-id "$DOMAIN" --method "$m" --task "$t" \
    --episodes "$EPISODES" --seeds 0 --out "$run" --max-faults 50 --no-progress "${resume[@]}"
done; done
analyse && "$PY" experiments/hitl_findings.py "$OUT"
