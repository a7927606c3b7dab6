"""DSRL in a real adaptation run (mecanum Corridor5KeepRight) and the wall time of the paper's budget.

In one process, one torch thread, the allocator tuned as `adapt` tunes it:
1. reference A: the bare env (mecanum Corridor5KeepRight, zero actions), env steps per CPU second;
2. reference B: a plain `SACCore` update on an MLP actor/critic (flat 5 + 4N state, 256x256, batch
   256), updates per CPU second -- "ordinary SAC" on the same CPU;
3. DSRL runs through `socnav_mj.pipeline.adapt.adapt_seed` (the real loop: warm-up, steered acting,
   UTD-1 updates, paired base episodes), once as shipped (exact) and once with
   `--cache-base-features`; their timers split env / acting / update time;
4. the references again (their means bracket the runs), then ratios.
The loop's timers read process CPU time in this benchmark (`time.perf_counter` is pointed at
`time.process_time` while the runs go), so other jobs on the shared machine do not count against
them. From the learning-phase episodes: env steps per episode, updates per episode, CPU per update,
per env step of acting and of the env, and per paired base episode; then the 5,000-episode cost of
one seed, and of 3 seeds on this 2-core machine (3 processes, one thread each, on 2 cores: the
CPU total over 2), with the base's own mean episode length (the adapted policy's changes as it
learns: a first-order estimate).
Base: the shipped base if present, else a random-weight base of its architecture (episodes then
assumed 46 steps, the shipped base's mean on this task).

    python benchmarks/bench_dsrl.py [--episodes 24] [--learning-starts 150]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.algos.replay import ReplayBuffer  # noqa: E402
from socnav_mj.algos.runtime import tune_allocator  # noqa: E402
from socnav_mj.algos.sac_core import SACCore  # noqa: E402
from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy  # noqa: E402
from socnav_mj.gym import SocNavEnv  # noqa: E402
from socnav_mj.nets import GaussianActor, GraphEncoder, TwinQ  # noqa: E402
from socnav_mj.pipeline.adapt import AdaptSettings, adapt_seed  # noqa: E402
from socnav_mj.policies.base import DEFAULT_BASE, load_base_policy  # noqa: E402

TASK, ROBOT = "Corridor5KeepRight", "mecanum"
EPISODES_PAPER, SEEDS, CORES = 5000, 3, 2
ASSUMED_EPISODE_STEPS = 46.0  # the shipped base's mean on Corridor5KeepRight (used without it)


class FlatEncoder(nn.Module):
    """The paper's flat state [robot, pedestrians] (masked), no GNN: the plain-SAC reference."""

    def __init__(self, n: int) -> None:
        super().__init__()
        self.out_dim = 5 + 4 * n

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        peds = obs["pedestrians"] * obs["mask"].unsqueeze(-1)
        return torch.cat([obs["robot"], peds.flatten(1)], dim=-1)


def bare_env_steps_per_cpu_s(steps: int = 400) -> float:
    env = SocNavEnv(task=TASK, robot=ROBOT)
    env.reset(seed=0)
    zero = np.zeros(2, np.float32)
    c0 = time.process_time()
    for i in range(steps):
        _, _, term, trunc, _ = env.step(zero)
        if term or trunc:
            env.reset(seed=i)
    rate = steps / (time.process_time() - c0)
    env.close()
    return rate


def mlp_sac_updates_per_cpu_s(n_updates: int = 60, n: int = 5) -> float:
    rng = np.random.default_rng(0)

    def obs(k: int) -> dict[str, np.ndarray]:
        return {"robot": rng.normal(size=(k, 5)).astype(np.float32),
                "pedestrians": rng.normal(size=(k, n, 4)).astype(np.float32),
                "mask": np.ones((k, n), np.float32)}

    rb = ReplayBuffer(4000, n)
    rb.add(obs(4000), rng.uniform(-1, 1, (4000, 2)), rng.normal(size=4000), obs(4000), np.zeros(4000))
    core = SACCore(GaussianActor(FlatEncoder(n), 2, (256, 256)), TwinQ(FlatEncoder(n), 2, (256, 256)),
                   gamma=0.99, tau=0.005, actor_lr=3e-4, critic_lr=3e-4, alpha_lr=3e-4)
    core.update(rb.sample(256, rng))
    c0 = time.process_time()
    for _ in range(n_updates):
        core.update(rb.sample(256, rng))
    return n_updates / (time.process_time() - c0)


def pick_base() -> tuple[object, str, bool]:
    """(base, description, is_shipped). Without the shipped file: random weights with the shipped
    architecture (GATv2 64x4, denoiser 256 x 3), since the per-update cost depends only on the
    architecture (the toy bases of the tests are smaller)."""
    if DEFAULT_BASE.is_file():
        return load_base_policy(DEFAULT_BASE), f"shipped ({DEFAULT_BASE.name})", True
    torch.manual_seed(0)
    enc = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 64, "heads": 4, "num_layers": 1}
    return (DiffusionPolicy(GraphEncoder(**enc), 128, DiffusionConfig(hidden_dim=256, num_layers=3),
                            encoder_config=enc),
            "random weights, shipped architecture (GATv2 64x4, denoiser 256x3)", False)


def measure(base: Any, episodes: int, learning_starts: int, cache: bool) -> dict[str, Any]:
    """One adapt_seed run with CPU-time timers; per-episode figures of its learning phase."""
    settings = AdaptSettings(task=TASK, robot=ROBOT, episodes=episodes, traj_window=0,
                             overrides={"learning_starts": learning_starts}, checkpoint_minutes=1e9,
                             cache_base_features=cache)
    wall_clock = time.perf_counter
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "seed_0"
        w0, c0 = wall_clock(), time.process_time()
        time.perf_counter = time.process_time  # the loop's timers: CPU seconds of this process
        try:
            summary = adapt_seed(settings, 0, run_dir, progress=False, base=base)
        finally:
            time.perf_counter = wall_clock
        wall, cpu = wall_clock() - w0, time.process_time() - c0
        with open(run_dir / "episodes.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        with open(run_dir / "base_episodes.csv", newline="") as f:
            base_rows = list(csv.DictReader(f))
    if summary["updates"] == 0:
        raise SystemExit("no updates ran: raise --episodes or lower --learning-starts")
    inc = {k: np.diff([0.0, *[float(r[k]) for r in rows]]) for k in ("env_s", "act_s", "update_s", "wall_s")}
    upd = np.diff([0, *[int(r["updates"]) for r in rows]])
    learn = [i for i in range(len(rows)) if upd[i] > 0 and (i == 0 or upd[i - 1] > 0)]  # full episodes
    steps = np.array([int(rows[i]["steps"]) for i in learn])
    n_upd = np.array([int(upd[i]) for i in learn])
    per = {k: float(sum(inc[k][i] for i in learn)) for k in inc}
    base_steps = float(sum(int(base_rows[i]["steps"]) for i in learn))
    other = per["wall_s"] - per["env_s"] - per["act_s"] - per["update_s"]  # the paired base episode
    return {
        "cache_base_features": cache, "wall_s": round(wall, 2), "process_cpu_s": round(cpu, 2),
        "env_steps": summary["total_steps"], "updates": summary["updates"], "episodes": len(rows),
        "learning_episodes_measured": len(learn),
        "env_steps_per_episode": round(float(steps.mean()), 2),
        "updates_per_episode": round(float(n_upd.mean()), 2),
        "cpu_ms_per_update": round(1e3 * per["update_s"] / n_upd.sum(), 2),
        "cpu_ms_per_env_step_env": round(1e3 * per["env_s"] / steps.sum(), 3),
        "cpu_ms_per_env_step_acting": round(1e3 * per["act_s"] / steps.sum(), 3),
        "cpu_ms_per_base_reference_step": round(1e3 * other / max(base_steps, 1.0), 3),
        "cpu_s_per_learning_episode": round(per["wall_s"] / len(learn), 3),
        "update_share_of_episode": round(per["update_s"] / per["wall_s"], 3),
        "base_episode_steps_mean": round(float(np.mean([int(r["steps"]) for r in base_rows])), 1),
    }


def extrapolate(m: dict[str, Any], episode_steps: float) -> dict[str, Any]:
    """The 5,000-episode cost from the per-step and per-update figures, at `episode_steps` steps
    per episode (UTD 1: one update per env step) and a paired base episode of the same length."""
    per_step_ms = (m["cpu_ms_per_env_step_env"] + m["cpu_ms_per_env_step_acting"]
                   + m["cpu_ms_per_update"] * m["updates_per_episode"] / m["env_steps_per_episode"]
                   + m["cpu_ms_per_base_reference_step"])
    per_episode_s = per_step_ms * episode_steps / 1e3
    one_seed_h = EPISODES_PAPER * per_episode_s / 3600
    return {"cpu_s_per_episode": round(per_episode_s, 3), "hours_one_seed_one_core": round(one_seed_h, 2),
            f"hours_{SEEDS}_seeds_on_{CORES}_cores": round(SEEDS * one_seed_h / CORES, 2)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=24)
    p.add_argument("--learning-starts", type=int, default=150)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "dsrl.json"))
    a = p.parse_args()
    torch.set_num_threads(1)
    tune_allocator()
    base, base_kind, shipped = pick_base()

    ref_env, ref_upd = [bare_env_steps_per_cpu_s()], [mlp_sac_updates_per_cpu_s()]
    runs = {"exact": measure(base, a.episodes, a.learning_starts, cache=False),
            "cache_base_features": measure(base, a.episodes, a.learning_starts, cache=True)}
    ref_env.append(bare_env_steps_per_cpu_s())
    ref_upd.append(mlp_sac_updates_per_cpu_s())
    ep_len = runs["exact"]["base_episode_steps_mean"] if shipped else ASSUMED_EPISODE_STEPS
    result = {
        "setup": {
            "task": TASK, "robot": ROBOT, "base": base_kind, "episodes": a.episodes,
            "learning_starts": a.learning_starts, "batch_size": 256, "utd": 1.0, "torch_threads": 1,
            "torch": torch.__version__, "python": platform.python_version(), "cpu_count": os.cpu_count(),
            "load_average_1min": os.getloadavg()[0], "timers": "process CPU time",
            "note": "shared 2-core machine; paired base episodes included",
        },
        "runs": runs,
        "reference": {"bare_env_steps_per_cpu_s": [round(x, 1) for x in ref_env],
                      "mlp_sac_updates_per_cpu_s": [round(x, 2) for x in ref_upd]},
        "ratios": {
            "dsrl_update_vs_mlp_sac_update_speed": {
                k: round(1e3 / r["cpu_ms_per_update"] / float(np.mean(ref_upd)), 3) for k, r in runs.items()},
            "env_step_in_run_vs_bare_env_speed": round(
                1e3 / runs["exact"]["cpu_ms_per_env_step_env"] / float(np.mean(ref_env)), 3),
            "cache_base_features_update_speedup": round(
                runs["exact"]["cpu_ms_per_update"] / runs["cache_base_features"]["cpu_ms_per_update"], 3),
        },
        "extrapolation_5000_episodes": {
            "episode_steps": ep_len,
            **{k: extrapolate(r, ep_len) for k, r in runs.items()},
            "assumes": f"{EPISODES_PAPER} episodes of {ep_len} steps, UTD 1, a paired base episode each; "
                       f"{SEEDS} seeds as {SEEDS} one-thread processes sharing {CORES} otherwise idle "
                       "cores (CPU total / cores); Corridor5KeepRight (Circle15 has 15 pedestrians: "
                       "its updates cost more, see updates.json)",
        },
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: result[k] for k in ("runs", "ratios", "extrapolation_5000_episodes")}, indent=2))


if __name__ == "__main__":
    main()
