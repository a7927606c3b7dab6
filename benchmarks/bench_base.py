"""Latency and throughput of the shipped base policy (DDIM-5, GATv2 included), one CPU thread.

Measured on real observations (Square30: 30 pedestrian slots, all present; Corridor5: 5 slots):
  - `act_b1`: BasePolicy.act(obs, noise=w) at batch 1, numpy in / numpy out -- what DSRL pays per env step
    (target: <= 2 ms on one core);
  - `sample_b1`: DiffusionPolicy.sample on prepared tensors (the same without numpy conversion);
  - `sample_b256`: one batched decode of 256 (obs, noise) pairs -> actions per second;
  - `mlp_b1`: the reference, one forward of a plain MLP 125 -> 256 -> 256 -> 256 -> 2 at batch 1 (125 = the
    flat Square30 state 5 + 4*30), so the JSON carries a machine-independent ratio.
If the base file is missing, distill's default architecture is timed with untrained weights (the JSON
says so): the decode cost does not depend on the weights. Cases are interleaved over repeats so the shared machine's load hits all alike; medians are reported
(wall and thread-CPU time). Writes benchmarks/results/base_policy.json.

    python benchmarks/bench_base.py [--base PATH] [--repeats 7] [--calls 200]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.algos.replay import obs_to_torch  # noqa: E402
from socnav_mj.bench import time_calls  # noqa: E402
from socnav_mj.policies.base import DEFAULT_BASE, load_base_policy  # noqa: E402

BIG = 256


def real_obs(task: str, robot: str, steps: int = 5) -> dict[str, np.ndarray]:
    import gymnasium

    import socnav_mj  # noqa: F401

    env = gymnasium.make(f"socnav_mj/{task}-v0", robot=robot)
    obs, _ = env.reset(seed=1000)
    for _ in range(steps):
        nxt, _, term, trunc, _ = env.step(np.array([0.5, 0.0], np.float32))
        if term or trunc:
            break
        obs = nxt
    env.close()
    return obs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, default=DEFAULT_BASE)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--big-calls", type=int, default=10)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "base_policy.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.base.is_file():
        base, weights = load_base_policy(args.base), "trained"
    else:  # latency depends on the architecture only: time distill's default one, untrained
        from socnav_mj.pipeline.distill import DistillSpec, build_policy
        from socnav_mj.policies.base import BasePolicy

        base, weights = BasePolicy(build_policy(DistillSpec(steps=1))), "untrained (base file missing)"
        print(f"{args.base} not found: timing distill's default architecture with untrained weights",
              file=sys.stderr)
    policy = base.policy
    checksum = base.checksum()
    gen = torch.Generator().manual_seed(0)

    sq, co = real_obs("Square30", "holonomic"), real_obs("Corridor5", "holonomic")
    w1 = np.random.default_rng(0).standard_normal(2).astype(np.float32)
    sq_t, _ = obs_to_torch(sq)
    w1_t = torch.as_tensor(w1)[None]
    big = {k: np.repeat(v[None], BIG, 0) for k, v in sq.items()}
    big["pedestrians"] = big["pedestrians"] + np.random.default_rng(1).normal(0, 0.3, big["pedestrians"].shape).astype(np.float32)
    big_t, _ = obs_to_torch(big)
    w_big = torch.randn(BIG, 2, generator=gen)
    reference = nn.Sequential(nn.Linear(125, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
                              nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 2)).eval()  # fmt: skip
    flat = torch.cat([sq_t["robot"], sq_t["pedestrians"].flatten(1)], dim=-1)

    def mlp() -> object:
        with torch.no_grad():
            return reference(flat)

    cases: dict[str, tuple[Callable[[], object], int]] = {
        "act_b1_square30": (lambda: base.act(sq, noise=w1), args.calls),
        "act_b1_corridor5": (lambda: base.act(co, noise=w1), args.calls),
        "sample_b1_square30": (lambda: policy.sample(sq_t, noise=w1_t), args.calls),
        "sample_b256_square30": (lambda: policy.sample(big_t, noise=w_big), args.big_calls),
        "mlp_b1": (mlp, args.calls),
    }
    for fn, _ in cases.values():
        for _ in range(5):
            fn()
    wall: dict[str, list[float]] = {k: [] for k in cases}
    cpu: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.repeats):
        for name, (fn, calls) in cases.items():
            w, c = time_calls(fn, calls)
            wall[name].append(w)
            cpu[name].append(c)
    med = {k: statistics.median(v) * 1e6 for k, v in wall.items()}
    cmed = {k: statistics.median(v) * 1e6 for k, v in cpu.items()}
    assert base.checksum() == checksum
    result = {
        "setup": {
            "base": str(args.base), "base_checksum": checksum, "weights": weights, "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(), "python": platform.python_version(),
            "cpu": platform.machine(), "processor": platform.processor(),
            "encoder_config": policy.encoder_config,
            "diffusion_config": {k: v for k, v in vars(policy.config).items() if v is not None},
            "params": sum(p.numel() for p in policy.parameters()),
            "reference": "MLP 125-256-256-256-2 (ReLU), one forward at batch 1, no_grad",
            "repeats": args.repeats, "calls_per_repeat": {k: c for k, (_, c) in cases.items()},
            "note": "shared 2-core machine; medians of interleaved repeats; compare ratios, not absolutes",
        },
        "wall_us_median": {k: round(v, 1) for k, v in med.items()},
        "cpu_us_median": {k: round(v, 1) for k, v in cmed.items()},
        "latency_b1_ms": round(med["act_b1_square30"] / 1e3, 3),
        "latency_b1_ms_cpu": round(cmed["act_b1_square30"] / 1e3, 3),
        "latency_target_ms": 2.0,
        "meets_target": bool(cmed["act_b1_square30"] / 1e3 <= 2.0),
        "actions_per_s_b256": round(BIG / (med["sample_b256_square30"] / 1e6), 1),
        "ratio_act_b1_vs_mlp_b1": round(med["act_b1_square30"] / med["mlp_b1"], 2),
        "ratio_act_b1_vs_mlp_b1_cpu": round(cmed["act_b1_square30"] / cmed["mlp_b1"], 2),
    }  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "setup"}, indent=2))


if __name__ == "__main__":
    main()
