#!/usr/bin/env bash
# Fig. per_eval_sim on the three Corridor5 conventions from the committed logs:
# results/compare/corridor5_area_keep_left_v0_200ep/ (see its README.md for the runs behind it).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=results/compare/corridor5_area_keep_left_v0_200ep
DSRL=results/dsrl/qsm_base_noise_bound_1/logs
KR=results/compare/corridor5_keep_right_v0_200ep/logs
SRC=()
for t in Corridor5Area Corridor5KeepLeft; do
  SRC+=(--source "dsrl/$t-v0:0,1=$DSRL/$t/")
  for m in residual policy_decorator dppo; do SRC+=(--source "$m/$t-v0:0,1=$OUT/logs/$t-v0/${m}_"); done
done
for m in dsrl residual policy_decorator dppo; do SRC+=(--source "$m/Corridor5KeepRight-v0=$KR/${m}_"); done
python experiments/compare_from_logs.py --episodes 200 --window 50 --out "$OUT" "${SRC[@]}"
