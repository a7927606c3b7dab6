"""A toy diffusion base policy for developing and testing DSRL before the shipped base exists.

Why: DSRL needs a frozen diffusion policy to steer. The real one (multi-seed QSM) takes hours;
this distils a few thousand (obs, action) pairs from CrowdNav's ORCA robot on the holonomic robot into
a small `DiffusionPolicy` in a couple of minutes. To give the noise something to steer, half of the
episodes are driven by ORCA towards a goal shifted sideways (left or right, chosen per episode), so the
action distribution is bimodal where pedestrians are met. It is NOT the paper's base; never report
numbers from it as results.

    python experiments/dsrl_toy_base.py --out runs/toy_base.pt [--episodes 120] [--steps 3000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy  # noqa: E402
from socnav_mj.nets import GraphEncoder  # noqa: E402
from socnav_mj.policies import make_policy  # noqa: E402


class _SideORCA:
    """ORCA towards the goal shifted by `offset` metres sideways (robot frame +y = left) while far."""

    def __init__(self, orca, offset: float) -> None:
        self.orca, self.offset = orca, offset

    def reset(self) -> None:
        self.orca.reset()

    def act(self, obs: dict) -> np.ndarray:
        robot = np.array(obs["robot"], dtype=np.float32)
        dist = float(np.hypot(robot[0], robot[1]))
        shift = self.offset * float(np.clip((dist - 1.5) / 3.0, 0.0, 1.0))
        robot[1] += shift
        return self.orca.act({**obs, "robot": robot})


def collect(task: str, episodes: int, seed0: int, n_slots: int | None = None) -> list[dict]:
    """(obs, action) pairs of ORCA / side-biased ORCA episodes on the holonomic robot."""
    from socnav_mj.gym import SocNavEnv

    env = SocNavEnv(task=task, robot="holonomic")
    orca = make_policy("orca", env)
    rng = np.random.default_rng(seed0)
    rows = []
    for ep in range(episodes):
        mode = ep % 3  # 0: plain ORCA, 1: pass left, 2: pass right
        policy = orca if mode == 0 else _SideORCA(orca, (1.5 if mode == 1 else -1.5) * rng.uniform(0.6, 1.0))
        obs, _ = env.reset(seed=seed0 + ep)
        policy.reset()
        done = False
        while not done:
            a = np.clip(policy.act(obs) + rng.normal(0.0, 0.05, 2), -1.0, 1.0).astype(np.float32)
            rows.append({k: np.array(v) for k, v in obs.items()} | {"action": a})
            obs, _, term, trunc, _ = env.step(a)
            done = term or trunc
    env.close()
    return rows


def pad(rows: list[dict], n: int) -> dict[str, torch.Tensor]:
    """Stack rows, padding pedestrian slots to n (tasks differ in N)."""
    out = {"robot": [], "pedestrians": [], "mask": [], "action": []}
    for r in rows:
        k = r["pedestrians"].shape[0]
        out["robot"].append(r["robot"])
        out["pedestrians"].append(np.concatenate([r["pedestrians"], np.zeros((n - k, 4), np.float32)]))
        out["mask"].append(np.concatenate([r["mask"], np.zeros(n - k, np.float32)]))
        out["action"].append(r["action"])
    return {k: torch.as_tensor(np.stack(v), dtype=torch.float32) for k, v in out.items()}


def build_toy_base(
    out: str | Path, episodes: int = 120, steps: int = 3000, seed: int = 0, hidden: int = 128,
    verbose: bool = True,
) -> DiffusionPolicy:
    """Collect, train with `DiffusionPolicy.loss`, save (atomic) to `out`; returns the policy."""
    torch.manual_seed(seed)
    t0 = time.perf_counter()
    rows = collect("Corridor5", episodes, 50_000 + seed * 1000) + collect(
        "Circle15", episodes // 3, 60_000 + seed * 1000
    )
    data = pad(rows, 15)
    n = len(data["action"])
    if verbose:
        print(f"collected {n} pairs in {time.perf_counter() - t0:.0f} s", flush=True)
    enc_cfg = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 32, "heads": 2, "num_layers": 1}
    policy = DiffusionPolicy(GraphEncoder(**enc_cfg), 64, DiffusionConfig(hidden_dim=hidden),
                             encoder_config=enc_cfg)
    optim = torch.optim.Adam(policy.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(seed)
    for step in range(steps):
        idx = torch.randint(0, n, (256,), generator=gen)
        loss = policy.loss({k: data[k][idx] for k in ("robot", "pedestrians", "mask")},
                           data["action"][idx], generator=gen)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        if verbose and step % 500 == 0:
            print(f"step {step} loss {loss.item():.4f}", flush=True)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    policy.save(out, metadata={"kind": "toy ORCA distillation (experiments/dsrl_toy_base.py)",
                               "pairs": n, "steps": steps})
    if verbose:
        print(f"saved {out} after {time.perf_counter() - t0:.0f} s", flush=True)
    return policy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/toy_base.pt")
    p.add_argument("--episodes", type=int, default=120)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    torch.set_num_threads(1)
    build_toy_base(a.out, a.episodes, a.steps, a.seed)


if __name__ == "__main__":
    main()
