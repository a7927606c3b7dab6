"""Seed-batched DSRL gradient steps (socnav_mj.algos.seed_stack) against the same seeds stepped one by one.

For S = 3 and S = 5 seeds of DSRL (shipped base architecture, Algorithm 1, batch 256, each seed on its
own replay and sampling RNG): S sequential `DSRLAgent.update` calls against one `StackedDSRL.update`
of the S agents, in the same process, interleaved over the repeats so the shared machine's load hits
both alike. Reported: seed-updates per second (S per stacked step) in process CPU time and wall time,
medians, and the ratio batched / sequential. With CUDA present (or `--device cuda`) the same on the GPU
(synchronised after each timed block). Writes benchmarks/results/seed_batch.json.

    python benchmarks/bench_seed_batch.py [--repeats 6] [--steps 4] [--task corridor5] [--device auto]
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

from socnav_mj.algos.dsrl import DSRLAgent, DSRLConfig  # noqa: E402
from socnav_mj.algos.runtime import device_name, resolve_device, tune_allocator  # noqa: E402
from socnav_mj.algos.seed_stack import StackedDSRL  # noqa: E402


def cases(base: Any, n_seeds: int, slots: int, device: torch.device
          ) -> dict[str, Callable[[int], None]]:
    """'sequential' and 'batched' runs of `k` gradient steps of every one of `n_seeds` seeds."""
    cfg = DSRLConfig.from_toml()
    runs: dict[str, Callable[[int], None]] = {}
    for mode in ("sequential", "batched"):
        agents = [DSRLAgent(base, cfg, seed=s, device=device) for s in range(n_seeds)]
        replays = [filled_replay(np.random.default_rng(10 + s), slots) for s in range(n_seeds)]
        rngs = [np.random.default_rng(s) for s in range(n_seeds)]
        stack = StackedDSRL(agents[0])
        sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)

        def run(k: int, agents=agents, replays=replays, rngs=rngs, stack=stack, mode=mode, sync=sync) -> None:
            for _ in range(k):
                batches = [rb.sample(BATCH, g) for rb, g in zip(replays, rngs, strict=True)]
                if mode == "batched":
                    stack.update(agents, batches)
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
    table = {(dev.type, s): cases(base, s, slots, dev) for dev in devices for s in args.seeds}
    for runs in table.values():  # warm-up: allocator, vmap tracing, CUDA context
        for fn in runs.values():
            fn(1)
    cpu: dict[tuple[str, int, str], list[float]] = {}
    wall: dict[tuple[str, int, str], list[float]] = {}
    for _ in range(args.repeats):
        for (dev, s), runs in table.items():
            for mode, fn in runs.items():
                t0, c0 = time.perf_counter(), time.process_time()
                fn(args.steps)
                n = args.steps * s  # seed-updates
                wall.setdefault((dev, s, mode), []).append(n / (time.perf_counter() - t0))
                cpu.setdefault((dev, s, mode), []).append(n / (time.process_time() - c0))

    def rate(d: dict[tuple[str, int, str], list[float]], dev: str, s: int, mode: str) -> float:
        return round(statistics.median(d[(dev, s, mode)]), 3)

    result: dict[str, Any] = {
        "setup": {
            "method": "dsrl (Algorithm 1, baselines/dsrl.toml)", "batch_size": BATCH, "task": args.task,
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
        rows: dict[str, Any] = {}
        for s in args.seeds:
            row: dict[str, Any] = {}
            for name, d in clock.items():
                if dev == "cuda" and name == "cpu":
                    continue  # the host's CPU time says nothing about the GPU's throughput
                seq, bat = rate(d, dev, s, "sequential"), rate(d, dev, s, "batched")
                row[name] = {"sequential": seq, "batched": bat, "ratio_batched_vs_sequential":
                             round(bat / seq, 3)}
            rows[f"seeds_{s}"] = row
        result[dev] = rows
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "setup"}, indent=2))


if __name__ == "__main__":
    main()
