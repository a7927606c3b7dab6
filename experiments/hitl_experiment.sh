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
# OUT/logs/<task>/<method>_seed_0[_base]_episodes.csv, the record: a run whose folder is gone and whose
# record has EPISODES is not rerun, and a shorter rerun never overwrites it. The record is analysed by
# experiments/compare_from_logs.py (Fig. real_compare) and experiments/hitl_traj_compare.py (Fig.
# real_traj_compare).
# Cost: one run (500 episode pairs at x10) took 80 min of wall time on two free cores, 31 min of it
# updates (DSRL on keep-left: 4,775 s, 1,837 s; DSRL on keep-right, on a day the updates ran at less than
# half that speed: 2.6 h; Policy Decorator on keep-right: 68 min). The stand-in's physics alone takes ~0.6
# of a core at x10, so runs go side by side only on a machine with a core per process (4 or more), each
# pipeline with its own stand-in on its own DDS domain; on two cores two pipelines overran about once an
# episode:
#   METHODS=dsrl DOMAIN=42 bash experiments/hitl_experiment.sh &
#   METHODS=policy_decorator DOMAIN=43 bash experiments/hitl_experiment.sh &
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
  logged "$1/seed_0/episodes.csv"
}

record() {  # task, method -> the prefix of the run's logs in the record
  echo "$OUT/logs/$1/${2}_"
}

logged() {  # log file -> episodes in it
  [[ -f $1 ]] && echo $(( $(wc -l < "$1") - 1 )) || echo 0
}

keep_logs() {  # run folder, record prefix: the run's logs into the record, unless the record is longer
  local run=$1 rec=$2 f
  [[ -f $run/episodes.csv ]] || return 0
  (( $(logged "$run/episodes.csv") >= $(logged "${rec}seed_0_episodes.csv") )) || {
    echo "analyse: $run has fewer episodes than ${rec}seed_0_episodes.csv; the record is kept"; return 0; }
  mkdir -p "$(dirname "$rec")"
  cp "$run/episodes.csv" "${rec}seed_0_episodes.csv"
  cp "$run/base_episodes.csv" "${rec}seed_0_base_episodes.csv"
  for f in link_timing.json faults.jsonl; do
    [[ -f $run/$f ]] && cp "$run/$f" "${rec}seed_0_$f"
  done
  return 0
}

analyse() {  # every run with a window's worth, over the common budget; OUT/logs is the record
  local src=() n t m rec done_min=""
  for t in $TASKS; do for m in $METHODS; do
    rec=$(record "$t" "$m")
    keep_logs "$ROOT/$m/$t/seed_0" "$rec"
    n=$(logged "${rec}seed_0_episodes.csv")
    if [[ $n -lt $WINDOW ]]; then
      echo "analyse: $m on $t left out ($n episodes, fewer than a window of $WINDOW)"
      continue
    fi
    [[ -z $done_min || $n -lt $done_min ]] && done_min=$n
    src+=(--source "$m/$t:0=$rec")
  done; done
  [[ -n $done_min ]] || { echo "analyse: no run has a window of $WINDOW episodes yet"; return 1; }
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

todo=()  # "method task" of the runs still to go
for t in $TASKS; do for m in $METHODS; do
  run="$ROOT/$m/$t"
  [[ $(episodes_done "$run") -ge $EPISODES ]] && continue
  if [[ ! -d $run && $(logged "$(record "$t" "$m")seed_0_episodes.csv") -ge $EPISODES ]]; then
    echo "== $m on $t: $EPISODES episodes in the record $OUT/logs/$t (its run folder is gone); not rerun"
    continue
  fi
  todo+=("$m $t")
done; done

if [[ ${#todo[@]} -gt 0 ]]; then
  mkdir -p "$ROOT"
  STANDIN_LOG="$ROOT/standin_domain_$DOMAIN.log"
  "$PY" -m socnav_mj.cli hitl standin --time-scale "$SCALE" --domain-id "$DOMAIN" > "$STANDIN_LOG" 2>&1 &
  STANDIN=$!
  trap 'kill -INT $STANDIN 2>/dev/null; wait $STANDIN 2>/dev/null || true' EXIT
  for _ in $(seq 100); do grep -q ready "$STANDIN_LOG" && break; sleep 0.2; done
  grep -q ready "$STANDIN_LOG" || { cat "$STANDIN_LOG"; echo "the stand-in did not start" >&2; exit 1; }
fi
for item in "${todo[@]}"; do
  read -r m t <<< "$item"
  run="$ROOT/$m/$t"
  resume=(); [[ -f $run/seed_0/checkpoint.pt ]] && resume=(--resume)
  echo "== $m on $t: $(episodes_done "$run") -> $EPISODES episodes"
  "$PY" -m socnav_mj.cli hitl adapt --link dds --domain-id "$DOMAIN" --method "$m" --task "$t" \
    --episodes "$EPISODES" --seeds 0 --out "$run" --max-faults 50 --no-progress "${resume[@]}"
done
analyse && "$PY" experiments/hitl_findings.py "$OUT"
