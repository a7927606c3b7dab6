#!/usr/bin/env bash
# The device checks, run once on a machine with a CUDA GPU (from the repository root):
#
#     bash benchmarks/gpu_check.sh            # uses .venv/bin/python if present, else python3
#     PYTHON=/path/to/python bash benchmarks/gpu_check.sh
#
# 1. the CUDA tests of tests/test_device.py (they skip on machines without a GPU, so this is the
#    run where they count) plus the CPU equivalence and device tests next to them;
# 2. a smoke run of `socnav-mj adapt --device cuda` (3 episodes, a short warm-up) and
#    its resume on the CPU, as a user would do it;
# 3. the update benchmark with its GPU rows (benchmarks/bench_updates.py --device cuda), the
#    DDIM latencies on the GPU and the seed-batched steps against the seeds one by one on the GPU
#    (benchmarks/bench_seed_batch.py --device cuda, its CPU rows beside them), written to
#    benchmarks/results/updates_gpu.json, diffusion_gpu.json and seed_batch_gpu.json.
# It needs torch with CUDA in that environment (pip install torch==2.13.0 with the CUDA wheel) and
# stable-baselines3 for the reference rows. Everything is written under benchmarks/results/ and a
# temporary run folder; the output ends with PASS or FAIL.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-}"
if [ -z "$PY" ]; then
  if [ -x .venv/bin/python ]; then PY=.venv/bin/python; else PY=python3; fi
fi
status=0
"$PY" - <<'EOF' || { echo "FAIL: torch sees no CUDA GPU here"; exit 2; }
import sys, torch
print("torch", torch.__version__, "cuda", torch.version.cuda, "available", torch.cuda.is_available())
if not torch.cuda.is_available():
    sys.exit(1)
print("device 0:", torch.cuda.get_device_name(0))
EOF

echo "== 1. CUDA tests (tests/test_device.py) and the CPU equivalence tests"
timeout 1800 "$PY" -m pytest tests/test_device.py tests/test_update_equivalence.py -q -rs \
  || status=1

echo "== 2. adapt --device cuda, then resumed on the CPU"
run_dir="$(mktemp -d)"
trap 'rm -rf "$run_dir"' EXIT
timeout 1800 "$PY" -m socnav_mj.cli adapt --task Corridor5KeepRight --method dsrl --robot holonomic \
  --episodes 3 --seeds 0 --out "$run_dir/dsrl" --device cuda --set learning_starts=60 --set batch_size=64 \
  --no-progress --json > "$run_dir/gpu.json" || status=1
timeout 1800 "$PY" -m socnav_mj.cli adapt --task Corridor5KeepRight --method dsrl --robot holonomic \
  --episodes 4 --seeds 0 --out "$run_dir/dsrl" --device cpu --set learning_starts=60 --set batch_size=64 --resume \
  --no-progress --json > "$run_dir/cpu.json" || status=1
"$PY" - "$run_dir" <<'EOF' || status=1
import json, sys
from pathlib import Path
d = Path(sys.argv[1])
config = json.loads((d / "dsrl" / "seed_0" / "config.json").read_text())
print("recorded device:", config["device"])
assert config["device"].startswith("cuda"), config["device"]
out = json.loads((d / "cpu.json").read_text())
assert out["runs"][0]["episodes"] == 4, out
gpu = json.loads((d / "gpu.json").read_text())
assert gpu["runs"][0]["updates"] > 0, gpu  # the GPU run did gradient steps
print("GPU updates", gpu["runs"][0]["updates"], "; resumed on the CPU to episode", out["runs"][0]["episodes"])
EOF

echo "== 3. benchmarks with GPU rows"
timeout 1800 "$PY" benchmarks/bench_updates.py --device cuda --repeats 3 \
  --out benchmarks/results/updates_gpu.json || status=1
timeout 900 "$PY" benchmarks/bench_diffusion.py --device cuda --repeats 5 \
  --out benchmarks/results/diffusion_gpu.json || status=1
timeout 1800 "$PY" benchmarks/bench_seed_batch.py --device cuda --repeats 6 \
  --out benchmarks/results/seed_batch_gpu.json || status=1

if [ "$status" = 0 ]; then echo "PASS"; else echo "FAIL"; fi
exit "$status"
