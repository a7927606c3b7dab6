"""Seed-batched gradient steps (socnav_mj.algos.seed_stack) against the same seeds stepped one by one.

For S = 3 and S = 5 seeds of DSRL (Algorithm 1) and of residual RL (whose step Policy Decorator shares),
each with its baselines/*.toml config on the shipped base architecture, batch 256, each seed on its own
replay and sampling RNG: S sequential `agent.update` calls against one stacked step of the S agents,
in the same process, interleaved over the repeats so the shared machine's load hits both alike. Reported: seed-updates per second (S per stacked step) in process CPU time and wall time,
medians, and the ratio batched / sequential. With CUDA present (or `--device cuda`) the same on the GPU
(synchronised after each timed block). Writes benchmarks/results/seed_batch.json.

    python benchmarks/bench_seed_batch.py [--repeats 6] [--steps 4] [--task corridor5] [--device auto]
        [--methods dsrl residual] [--seeds 3 5]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_updates import BATCH, TASK_SLOTS, filled_replay, shipped_base  # noqa: E402

from socnav_mj.algos.registry import get_method  # noqa: E402
from socnav_mj.algos.runtime import device_name, resolve_device, tune_allocator  # noqa: E402
from socnav_mj.algos.seed_stack import StackedUpdate  # noqa: E402


def cases(base: Any, method: str, n_seeds: int, slots: int, device: torch.device
          ) -> dict[str, Callable[[int], None]]:
    """'sequential' and 'batched' runs of `k` gradient steps of every one of `n_seeds` seeds."""
    m = get_method(method, "adaptation")
    cfg = m.make_config()
    runs: dict[str, Callable[[int], None]] = {}
    for mode in ("sequential", "batched"):
        agents = [m.make_agent(cfg, s, base=base, device=device) for s in range(n_seeds)]
        replays = [filled_replay(np.random.default_rng(10 + s), slots, agents[0]) for s in range(n_seeds)]
        rngs = [np.random.default_rng(s) for s in range(n_seeds)]
        stack = StackedUpdate()
        sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)

        def run(k: int, agents=agents, replays=replays, rngs=rngs, stack=stack, mode=mode, sync=sync) -> None:
            for _ in range(k):
                batches = [rb.sample(BATCH, g) for rb, g in zip(replays, rngs, strict=True)]
                if mode == "batched":
                    stack(agents, batches)
                else:
                    for agent, batch in zip(agents, batches, strict=True):
                        agent.update(batch)
            sync()
        runs[mode] = run
    return runs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=6)
    ap.add_argument("--steps", type=int, default=4, help="gradient steps (of every seed) per timed block")
    ap.add_argument("--task", choices=sorted(TASK_SLOTS), default="corridor5")
    ap.add_argument("--seeds", type=int, nargs="+", default=[3, 5])
    ap.add_argument("--methods", nargs="+", default=["dsrl", "residual"])
    ap.add_argument("--device", default="auto")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "seed_batch.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    tune_allocator()
    base, base_note = shipped_base()
    devices = [torch.device("cpu")]
    gpu = resolve_device(args.device)
    if gpu.type == "cuda":
        devices.append(gpu)
    slots = TASK_SLOTS[args.task]
    table = {(dev.type, m, s): cases(base, m, s, slots, dev)
             for dev in devices for m in args.methods for s in args.seeds}
    for runs in table.values():  # warm-up: allocator, vmap tracing, CUDA context
        for fn in runs.values():
            fn(1)
    cpu: dict[tuple[str, str, int, str], list[float]] = {}
    wall: dict[tuple[str, str, int, str], list[float]] = {}
    for _ in range(args.repeats):
        for (dev, m, s), runs in table.items():
            for mode, fn in runs.items():
                t0, c0 = time.perf_counter(), time.process_time()
                fn(args.steps)
                n = args.steps * s  # seed-updates
                wall.setdefault((dev, m, s, mode), []).append(n / (time.perf_counter() - t0))
                cpu.setdefault((dev, m, s, mode), []).append(n / (time.process_time() - c0))

    def rate(d: dict[tuple[str, str, int, str], list[float]], *key: Any) -> float:
        return round(statistics.median(d[key]), 3)

    result: dict[str, Any] = {
        "setup": {
            "methods": {m: f"baselines/{m}.toml" for m in args.methods}, "batch_size": BATCH,
            "task": args.task,
            "slots": slots, "base": base_note, "seeds": args.seeds, "repeats": args.repeats,
            "steps_per_block": args.steps, "torch": torch.__version__,
            "python": platform.python_version(), "cpu": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "torch_threads": 1, "load_average_1min_at_end": os.getloadavg()[0],
            "devices": {d.type: device_name(d) for d in devices},
            "unit": "seed-updates per second (one stacked step of S seeds = S), median over repeats",
            "note": "shared machine: compare the ratios, taken within one run; cpu = process CPU time",
        },
    }
    for dev in (d.type for d in devices):
        clock = {"cpu": cpu, "wall": wall}
        result[dev] = {}
        for m in args.methods:
            rows: dict[str, Any] = {}
            for s in args.seeds:
                row: dict[str, Any] = {}
                for name, d in clock.items():
                    if dev == "cuda" and name == "cpu":
                        continue  # the host's CPU time says nothing about the GPU's throughput
                    seq, bat = rate(d, dev, m, s, "sequential"), rate(d, dev, m, s, "batched")
                    row[name] = {"sequential": seq, "batched": bat,
                                 "ratio_batched_vs_sequential": round(bat / seq, 3)}
                rows[f"seeds_{s}"] = row
            result[dev][m] = rows
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "setup"}, indent=2))


if __name__ == "__main__":
    main()
