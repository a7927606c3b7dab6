#!/usr/bin/env bash
# Fig. per_eval_sim on the paper's four online-learning tasks (Circle15 and the three Corridor5 conventions)
# from the committed logs: results/compare/sim_v0_200ep/ (its README.md names the runs behind them).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=results/compare/sim_v0_200ep
DSRL=results/dsrl/qsm_base_noise_bound_1/logs
KR=results/compare/corridor5_keep_right_v0_200ep/logs
PY=${PY:-.venv/bin/python}
SRC=()
for t in Circle15 Corridor5Area Corridor5KeepLeft; do
  SRC+=(--source "dsrl/$t-v0=$DSRL/$t/")
  for m in residual policy_decorator dppo; do SRC+=(--source "$m/$t-v0=$OUT/logs/$t-v0/${m}_"); done
done
for m in dsrl residual policy_decorator dppo; do SRC+=(--source "$m/Corridor5KeepRight-v0=$KR/${m}_"); done
"$PY" experiments/compare_from_logs.py --episodes 200 --window 50 --out "$OUT" "${SRC[@]}"
