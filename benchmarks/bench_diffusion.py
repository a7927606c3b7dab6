"""DDIM-5 action latency (batch 1) and throughput (batch 256) of the frozen diffusion policy, one CPU thread.

The encoder is `socnav_mj.nets.GraphEncoder` (GATv2, default constructor) on observations with 30
pedestrian slots (70 % present); if it is not importable, a dense attention stand-in of similar cost is
used and the JSON says so. References measured in the same run, interleaved with the policy so that the
shared machine's load hits all of them alike:
  - one forward of a plain MLP 125 -> 256 -> 256 -> 256 -> 2 at batch 1 (the ratio baseline; 125 = the
    paper's flat state 5 + 4N),
  - the encoder alone (batch 1 and 256) and one denoiser call alone, to show where the time goes.
Wall and thread-CPU time are both reported (medians over repeats). Writes benchmarks/results/diffusion.json.

    python benchmarks/bench_diffusion.py [--repeats 7] [--calls 200]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.bench import time_calls  # noqa: E402
from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy  # noqa: E402

N_PEDS, BIG_BATCH, PRESENT = 30, 256, 0.7


class StandInGraphEncoder(nn.Module):
    """Fallback with GATv2-like cost: node MLPs (64) + one dense 2-head attention layer on the robot row."""

    def __init__(self, embed_dim: int = 64, heads: int = 2) -> None:
        super().__init__()
        self.robot = nn.Sequential(nn.Linear(5, embed_dim), nn.ReLU(), nn.Linear(embed_dim, embed_dim), nn.ReLU())
        self.ped = nn.Sequential(nn.Linear(4, embed_dim), nn.ReLU(), nn.Linear(embed_dim, embed_dim), nn.ReLU())
        self.lin_l, self.lin_r = nn.Linear(embed_dim, embed_dim), nn.Linear(embed_dim, embed_dim)
        self.att = nn.Parameter(torch.randn(embed_dim, heads) / embed_dim**0.5)
        self.heads, self.out_dim = heads, 2 * embed_dim

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        r = self.robot(obs["robot"])  # (B, E)
        x = torch.cat([r[:, None], self.ped(obs["pedestrians"])], dim=1)  # (B, 1+N, E)
        mask = torch.cat([torch.ones_like(obs["mask"][:, :1]), obs["mask"]], dim=1) > 0.5
        z = nn.functional.leaky_relu(self.lin_r(x[:, :1]) + self.lin_l(x), 0.2)  # (B, 1+N, E)
        score = (z @ self.att).masked_fill(~mask[..., None], float("-inf"))  # (B, 1+N, H)
        alpha = score.softmax(dim=1).mean(-1, keepdim=True)  # (B, 1+N, 1)
        h = nn.functional.elu((alpha * self.lin_l(x)).sum(1))  # (B, E)
        return torch.cat([r, h], dim=-1)  # (B, 2E)


def make_encoder() -> tuple[nn.Module, int, str]:
    try:
        from socnav_mj.nets import GraphEncoder
    except ImportError as exc:
        enc = StandInGraphEncoder()
        return enc, enc.out_dim, f"StandInGraphEncoder (GraphEncoder not importable: {exc})"
    enc = GraphEncoder()  # defaults: robot_dim 5, ped_dim 4, embed_dim 64, heads 2, num_layers 1
    return enc, enc.out_dim, "socnav_mj.nets.GraphEncoder()"


def random_obs(batch: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
    return {
        "robot": torch.randn(batch, 5, generator=gen),
        "pedestrians": torch.randn(batch, N_PEDS, 4, generator=gen),
        "mask": (torch.rand(batch, N_PEDS, generator=gen) < PRESENT).float(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--calls", type=int, default=200, help="batch-1 calls per timed repeat")
    ap.add_argument("--big-calls", type=int, default=10, help="batch-256 calls per timed repeat")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "diffusion.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)

    encoder, cond_dim, encoder_name = make_encoder()
    policy = DiffusionPolicy(encoder, cond_dim, DiffusionConfig()).freeze()
    reference = nn.Sequential(
        nn.Linear(5 + 4 * N_PEDS, 256), nn.Mish(), nn.Linear(256, 256), nn.Mish(),
        nn.Linear(256, 256), nn.Mish(), nn.Linear(256, 2),
    ).eval()

    obs1, obs_big = random_obs(1, gen), random_obs(BIG_BATCH, gen)
    w1, w_big = torch.randn(1, 2, generator=gen), torch.randn(BIG_BATCH, 2, generator=gen)
    flat1 = torch.cat([obs1["robot"], obs1["pedestrians"].flatten(1)], dim=-1)  # (1, 125)
    with torch.no_grad():
        cond1 = policy.encode(obs1)
    t1 = torch.full((1,), 80, dtype=torch.long)

    def no_grad(fn: Callable[[], object]) -> Callable[[], object]:
        def run() -> object:
            with torch.no_grad():
                return fn()

        return run

    cases: dict[str, tuple[Callable[[], object], int]] = {
        "ddim5_b1": (lambda: policy.sample(obs1, noise=w1), args.calls),
        "ddim5_b256": (lambda: policy.sample(obs_big, noise=w_big), args.big_calls),
        "mlp256x3_b1": (no_grad(lambda: reference(flat1)), args.calls),
        "encoder_b1": (no_grad(lambda: policy.encode(obs1)), args.calls),
        "denoiser_b1": (no_grad(lambda: policy.denoiser(w1, t1, cond1)), args.calls),
        "encoder_b256": (no_grad(lambda: policy.encode(obs_big)), args.big_calls),
    }
    for fn, _ in cases.values():  # warm-up
        for _ in range(5):
            fn()
    wall: dict[str, list[float]] = {k: [] for k in cases}
    cpu: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.repeats):  # interleaved, so load changes hit every case alike
        for name, (fn, calls) in cases.items():
            w, c = time_calls(fn, calls)
            wall[name].append(w)
            cpu[name].append(c)

    med_us = {k: round(statistics.median(v) * 1e6, 1) for k, v in wall.items()}
    min_us = {k: round(min(v) * 1e6, 1) for k, v in wall.items()}
    cpu_us = {k: round(statistics.median(v) * 1e6, 1) for k, v in cpu.items()}
    result = {
        "setup": {
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "python": platform.python_version(),
            "cpu": platform.machine(),
            "encoder": encoder_name,
            "cond_dim": cond_dim,
            "n_peds": N_PEDS,
            "present_fraction": PRESENT,
            "diffusion_config": {k: v for k, v in vars(policy.config).items() if v is not None},
            "denoiser_params": sum(p.numel() for p in policy.denoiser.parameters()),
            "encoder_params": sum(p.numel() for p in policy.encoder.parameters()),
            "reference": "MLP 125-256-256-256-2 (Mish), one forward at batch 1, no_grad",
            "repeats": args.repeats,
            "calls_per_repeat": {k: calls for k, (_, calls) in cases.items()},
        },
        "wall_us_per_call_median": med_us,
        "wall_us_per_call_min": min_us,
        "cpu_us_per_call_median": cpu_us,
        "ddim5_latency_b1_ms": round(med_us["ddim5_b1"] / 1e3, 3),
        "ddim5_actions_per_s_b256": round(BIG_BATCH / (med_us["ddim5_b256"] / 1e6), 1),
        "ratio_ddim5_b1_vs_mlp_b1": round(med_us["ddim5_b1"] / med_us["mlp256x3_b1"], 2),
        "ratio_ddim5_b1_vs_mlp_b1_cpu": round(cpu_us["ddim5_b1"] / cpu_us["mlp256x3_b1"], 2),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "setup"}, indent=2))


if __name__ == "__main__":
    main()
