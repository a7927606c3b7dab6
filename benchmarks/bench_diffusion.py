"""DDIM-5 action latency (batch 1) and throughput (batch 256) of the frozen base, against a plain MLP.

The base is the shipped one (GATv2 64x4 encoder + DDIM-5 denoiser 256x3), or a random-weight base of
that architecture when the file is missing (the cost depends only on the architecture; the JSON
says which). Observations have N = 15 pedestrian slots (Circle15), 70 % present. Cases, interleaved
over the repeats so that the shared machine's load hits them alike:
  - `ddim5_b1`: DiffusionPolicy.sample on prepared tensors at batch 1 (encoder + 5 denoising steps);
  - `act_b1`: BasePolicy.act, numpy in / numpy out, what the unsteered base costs per env step;
  - `dsrl_act_b1`: DSRLAgent.act_with_noise, the steered action (noise actor + decode) per env step;
  - `ddim5_b256`: one batched decode of 256 (obs, noise) pairs; also at 1 and at 2 torch threads
    in fresh child processes, alternated (an OpenMP pool spins after its parallel regions, and that
    CPU time would land on whatever is measured next in the same process);
  - `encoder_b1`, `denoiser_b1`: the parts of `ddim5_b1`;
  - `mlp256x3_b1`: the reference, one forward of an MLP 65 -> 256 -> 256 -> 256 -> 2 at batch 1
    (65 = the flat state 5 + 4N), so the JSON carries a machine-independent ratio.
With CUDA present (or `--device cuda`) the decode cases run on the GPU too. Process CPU time and
wall time, medians over repeats. Writes benchmarks/results/diffusion.json.

    python benchmarks/bench_diffusion.py [--repeats 7] [--calls 200] [--device auto] [--thread-rounds 2]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_updates import shipped_base  # noqa: E402

from socnav_mj.algos.dsrl import DSRLAgent, DSRLConfig  # noqa: E402
from socnav_mj.algos.replay import obs_to_torch  # noqa: E402
from socnav_mj.algos.runtime import device_name, resolve_device, tune_allocator  # noqa: E402
from socnav_mj.policies.base import BasePolicy  # noqa: E402

N_PEDS, BIG_BATCH, PRESENT = 15, 256, 0.7


def random_obs(batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {"robot": rng.normal(size=(batch, 5)).astype(np.float32),
            "pedestrians": rng.normal(size=(batch, N_PEDS, 4)).astype(np.float32),
            "mask": (rng.random((batch, N_PEDS)) < PRESENT).astype(np.float32)}


def timed(fn: Callable[[], object], calls: int, sync: Callable[[], None]) -> tuple[float, float]:
    """(wall s, process CPU s) per call."""
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(calls):
        fn()
    sync()
    return (time.perf_counter() - t0) / calls, (time.process_time() - c0) / calls


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--calls", type=int, default=200, help="batch-1 calls per timed repeat")
    ap.add_argument("--big-calls", type=int, default=10, help="batch-256 calls per timed repeat")
    ap.add_argument("--device", default="auto", help="GPU rows are added when this resolves to CUDA")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "diffusion.json")
    ap.add_argument("--thread-rounds", type=int, default=2, help="child processes per thread count")
    ap.add_argument("--threads-child", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    torch.set_num_threads(1)
    tune_allocator()
    gpu = resolve_device(args.device)
    rng = np.random.default_rng(0)
    policy, base_note = shipped_base()
    policy = policy.freeze()
    base = BasePolicy(policy)
    agent = DSRLAgent(policy, DSRLConfig.from_toml(), seed=0)
    reference = nn.Sequential(nn.Linear(5 + 4 * N_PEDS, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
                              nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 2)).eval()

    obs1_np = {k: v[0] for k, v in random_obs(1, rng).items()}
    obs1, _ = obs_to_torch(obs1_np)
    obs_big, _ = obs_to_torch(random_obs(BIG_BATCH, rng))
    w1_np = rng.standard_normal(2).astype(np.float32)
    w1, w_big = torch.as_tensor(w1_np)[None], torch.randn(BIG_BATCH, 2)
    flat1 = torch.cat([obs1["robot"], obs1["pedestrians"].flatten(1)], dim=-1)
    with torch.no_grad():
        cond1 = policy.encode(obs1)
    feats1 = policy.denoiser.cond_features(cond1) + policy._time_features()[0]

    def inference(fn: Callable[[], object]) -> Callable[[], object]:
        def run() -> object:
            with torch.inference_mode():
                return fn()
        return run

    none = lambda: None  # noqa: E731
    cases: dict[str, tuple[Callable[[], object], int, int, Callable[[], None]]] = {
        "ddim5_b1": (inference(lambda: policy.sample(obs1, noise=w1)), args.calls, 1, none),
        "act_b1": (lambda: base.act(obs1_np, noise=w1_np), args.calls, 1, none),
        "dsrl_act_b1": (lambda: agent.act_with_noise(obs1_np), args.calls, 1, none),
        "encoder_b1": (inference(lambda: policy.encode(obs1)), args.calls, 1, none),
        "denoiser_b1": (inference(lambda: policy.denoiser.forward_features(w1, feats1)), args.calls, 1,
                        none),
        "mlp256x3_b1": (inference(lambda: reference(flat1)), args.calls, 1, none),
        "ddim5_b256": (inference(lambda: policy.sample(obs_big, noise=w_big)), args.big_calls, 1, none),
    }
    if args.threads_child is not None:  # a child of the thread comparison: ddim5_b256 alone
        cases = {"ddim5_b256": cases["ddim5_b256"][:2] + (args.threads_child, none)}
    if gpu.type == "cuda":
        import copy

        gpol = copy.deepcopy(policy).to(gpu)
        g1 = {k: v.to(gpu) for k, v in obs1.items()}
        gbig = {k: v.to(gpu) for k, v in obs_big.items()}
        gw1, gwb = w1.to(gpu), w_big.to(gpu)
        sync = lambda: torch.cuda.synchronize(gpu)  # noqa: E731
        gbase = BasePolicy(gpol)
        cases |= {
            "cuda_ddim5_b1": (inference(lambda: gpol.sample(g1, noise=gw1)), args.calls, 1, sync),
            "cuda_act_b1": (lambda: gbase.act(obs1_np, noise=w1_np), args.calls, 1, sync),
            "cuda_ddim5_b256": (inference(lambda: gpol.sample(gbig, noise=gwb)), args.big_calls, 1, sync),
        }
    for fn, _, threads, sync in cases.values():  # warm-up
        torch.set_num_threads(threads)
        for _ in range(5):
            fn()
        sync()
    wall: dict[str, list[float]] = {k: [] for k in cases}
    cpu: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.repeats):
        for name, (fn, calls, threads, sync) in cases.items():
            torch.set_num_threads(threads)
            w, c = timed(fn, calls, sync)
            wall[name].append(w)
            cpu[name].append(c)
    torch.set_num_threads(1)
    if args.threads_child is not None:
        print(json.dumps({"wall": wall["ddim5_b256"], "cpu": cpu["ddim5_b256"]}))
        return
    threads: dict[str, dict[str, list[float]]] = {}
    for _ in range(args.thread_rounds):
        for t in (1, 2):
            proc = subprocess.run([sys.executable, __file__, "--threads-child", str(t), "--repeats",
                                   str(args.repeats), "--big-calls", str(args.big_calls),
                                   "--device", "cpu"],
                                  capture_output=True, text=True, timeout=1800, check=True)
            child = json.loads(proc.stdout.strip().splitlines()[-1])
            for clock in ("wall", "cpu"):
                threads.setdefault(str(t), {}).setdefault(clock, []).extend(child[clock])
    med_us = {k: round(statistics.median(v) * 1e6, 1) for k, v in wall.items()}
    cpu_us = {k: round(statistics.median(v) * 1e6, 1) for k, v in cpu.items()}
    th = {t: {c: round(statistics.median(v) * 1e6, 1) for c, v in d.items()} for t, d in threads.items()}
    result = {
        "setup": {
            "torch": torch.__version__, "python": platform.python_version(), "cpu": platform.machine(),
            "cpu_capability": torch.backends.cpu.get_cpu_capability(), "base": base_note,
            "encoder_config": policy.encoder_config, "n_peds": N_PEDS, "present_fraction": PRESENT,
            "diffusion_config": {k: v for k, v in vars(policy.config).items() if v is not None},
            "denoiser_params": sum(p.numel() for p in policy.denoiser.parameters()),
            "encoder_params": sum(p.numel() for p in policy.encoder.parameters()),
            "reference": f"MLP {5 + 4 * N_PEDS}-256-256-256-2 (ReLU), one forward at batch 1",
            "repeats": args.repeats, "torch_threads": {k: t for k, (_, _, t, _) in cases.items()},
            "calls_per_repeat": {k: calls for k, (_, calls, _, _) in cases.items()},
            "devices": {"cpu": "cpu", **({"cuda": device_name(gpu)} if gpu.type == "cuda" else {})},
            "note": "shared machine: read the ratios; cuda_* rows synchronise after each timed block",
        },
        "wall_us_per_call_median": med_us,
        "cpu_us_per_call_median": cpu_us,
        "ddim5_latency_b1_ms": round(med_us["ddim5_b1"] / 1e3, 3),
        "ddim5_latency_b1_ms_cpu": round(cpu_us["ddim5_b1"] / 1e3, 3),
        "act_latency_b1_ms_cpu": round(cpu_us["act_b1"] / 1e3, 3),
        "dsrl_act_latency_b1_ms_cpu": round(cpu_us["dsrl_act_b1"] / 1e3, 3),
        "ddim5_actions_per_s_b256": round(BIG_BATCH / (med_us["ddim5_b256"] / 1e6), 1),
        "ddim5_b256_us_by_threads_child_processes": th,
        "ddim5_b256_two_threads_wall_speedup": round(th["1"]["wall"] / th["2"]["wall"], 3),
        "ratio_ddim5_b1_vs_mlp_b1_cpu": round(cpu_us["ddim5_b1"] / cpu_us["mlp256x3_b1"], 2),
        "ratio_act_b1_vs_mlp_b1_cpu": round(cpu_us["act_b1"] / cpu_us["mlp256x3_b1"], 2),
    }
    if gpu.type == "cuda":
        result["cuda_ddim5_latency_b1_ms"] = round(med_us["cuda_ddim5_b1"] / 1e3, 3)
        result["cuda_ddim5_actions_per_s_b256"] = round(BIG_BATCH / (med_us["cuda_ddim5_b256"] / 1e6), 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "setup"}, indent=2))


if __name__ == "__main__":
    main()
