#!/usr/bin/env bash
# Evidence for the suite: reference robots on the fixed test seeds, and the dynamics-mismatch table.
#   bash experiments/reference_policies.sh
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
export OMP_NUM_THREADS=1
mkdir -p results
# ORCA and straight robots, holonomic, Circle15, 500 test seeds
$BIN/socnav-mj evaluate --task Circle15 --policy orca straight --robot holonomic --json --no-progress \
  > results/circle15_reference_holonomic.json
# CrowdNav check: the ORCA robot among 5 invisible (and visible) pedestrians
$BIN/python experiments/crowdnav_check.py > results/crowdnav_check_orca_circle5.json
# holonomic vs mecanum vs each dynamics profile
$BIN/python experiments/dynamics_mismatch.py --episodes 500
