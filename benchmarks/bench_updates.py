"""Gradient updates per second of every learner, against Stable-Baselines3 SAC measured in the same run.

The reference is SB3 SAC (MlpPolicy [256, 256], the width of our heads) on a Box observation of the
task's flat state 5 + 4N (the mask is our padding, not state), one per pedestrian count N. Every
update includes its replay sampling (SB3's `train()` samples its own buffer too). Cases run
interleaved over the repeats so the shared machine's load hits all alike; the medians of process
CPU time (all threads) and of wall time are reported, and the ratios are taken within a run.

Rows:
- per learner at N = 15 (Circle15) and N = 5 (Corridor5*): DSRL (Algorithm 1, the shipped base's
  architecture: GATv2 64x4 + DDIM-5 256x3), DSRL with the base-feature cache, residual RL, Policy
  Decorator, our GATv2 SAC and QSM experts; DPPO as env samples per second of its PPO update;
- DSRL and SB3 at 1 and 2 torch threads, each count in fresh child processes, alternated (an
  OpenMP worker pool spins after its parallel regions and that CPU time would land on whatever is
  measured next in the same process);
- DSRL and SB3 with glibc's default allocator settings instead of `tune_allocator()`;
- DSRL under bfloat16 autocast (`--bf16`, on by default) with its loss drift against float32;
- with CUDA present (or `--device cuda`), DSRL and SB3 on the GPU as well.
Writes benchmarks/results/updates.json.

    python benchmarks/bench_updates.py [--repeats 8] [--updates 4] [--device auto]
"""

from __future__ import annotations

import argparse
import copy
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

from socnav_mj.algos.dppo import DPPOAgent, DPPOConfig, Rollouts  # noqa: E402
from socnav_mj.algos.dsrl import DSRLAgent, DSRLConfig  # noqa: E402
from socnav_mj.algos.policy_decorator import PolicyDecoratorAgent, PolicyDecoratorConfig  # noqa: E402
from socnav_mj.algos.qsm import QSMAgent, QSMConfig  # noqa: E402
from socnav_mj.algos.replay import ReplayBuffer, obs_to_torch  # noqa: E402
from socnav_mj.algos.residual import ResidualAgent, ResidualConfig  # noqa: E402
from socnav_mj.algos.runtime import device_name, resolve_device, tune_allocator  # noqa: E402
from socnav_mj.algos.sac import SACAgent, SACConfig  # noqa: E402

BATCH, FILL = 256, 3000
TASK_SLOTS = {"circle15": 15, "corridor5": 5}


def random_obs(rng: np.random.Generator, n: int, slots: int) -> dict[str, np.ndarray]:
    return {"robot": rng.normal(size=(n, 5)).astype(np.float32),
            "pedestrians": rng.normal(size=(n, slots, 4)).astype(np.float32),
            "mask": (rng.random((n, slots)) < 0.7).astype(np.float32)}


def shipped_base() -> tuple[Any, str]:
    """The shipped base, or a random-weight base of its architecture (the cost is the same)."""
    from socnav_mj.policies.base import DEFAULT_BASE, load_base_policy

    if DEFAULT_BASE.is_file():
        return load_base_policy(DEFAULT_BASE).policy, f"shipped ({DEFAULT_BASE.name})"
    from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy
    from socnav_mj.nets import GraphEncoder

    torch.manual_seed(0)
    enc = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 64, "heads": 4, "num_layers": 1}
    return (DiffusionPolicy(GraphEncoder(**enc), 128, DiffusionConfig(), encoder_config=enc),
            "random weights, shipped architecture (GATv2 64x4, DDIM 256x3)")


def filled_replay(rng: np.random.Generator, slots: int, agent: Any = None) -> ReplayBuffer:
    """FILL random transitions with the agent's replay extras (computed as the loop computes them)."""
    extras = dict(getattr(agent, "replay_extras", {}) or {})
    rb = ReplayBuffer(FILL, slots, extra_dims=extras)
    s, s2 = random_obs(rng, FILL, slots), random_obs(rng, FILL, slots)
    kw: dict[str, np.ndarray] = {}
    if "base_action" in extras:
        kw["base_action"] = rng.uniform(-1, 1, (FILL, 2))
    if agent is not None and getattr(agent, "cache_base_features", False):
        with torch.no_grad():
            enc = [agent.transition_extras({k: v[i] for k, v in s.items()},
                                           {k: v[i] for k, v in s2.items()}) for i in range(FILL)]
        kw |= {k: np.stack([e[k] for e in enc]) for k in enc[0]}
    rb.add(s, rng.uniform(-1, 1, (FILL, 2)), rng.normal(size=FILL), s2, rng.random(FILL) < 0.05, **kw)
    return rb


def replay_updates(agent: Any, rb: ReplayBuffer, seed: int = 1) -> Callable[[int], None]:
    rng = np.random.default_rng(seed)

    def run(k: int) -> None:
        for _ in range(k):
            agent.update(rb.sample(BATCH, rng))
    return run


def sb3_sac(slots: int, device: str, rng: np.random.Generator) -> tuple[Callable[[int], None], str]:
    """SB3 SAC on a dummy Box env of the flat state 5 + 4N, its buffer filled."""
    import gymnasium as gym
    import stable_baselines3
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import configure

    dim = 5 + 4 * slots

    class FlatEnv(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        action_space = gym.spaces.Box(-1, 1, (2,), np.float32)

        def reset(self, seed=None, options=None):  # noqa: ANN001, ANN202
            return np.zeros(dim, np.float32), {}

        def step(self, action):  # noqa: ANN001, ANN202
            return np.zeros(dim, np.float32), 0.0, False, False, {}

    model = SAC("MlpPolicy", FlatEnv(), batch_size=BATCH, buffer_size=FILL, device=device, seed=0)
    model.set_logger(configure(None, [""]))
    for _ in range(FILL):
        model.replay_buffer.add(rng.normal(size=(1, dim)).astype(np.float32),
                                rng.normal(size=(1, dim)).astype(np.float32),
                                rng.uniform(-1, 1, (1, 2)).astype(np.float32),
                                rng.normal(size=1).astype(np.float32), np.array([rng.random() < 0.05]),
                                [{}])
    note = f"stable-baselines3 {stable_baselines3.__version__} SAC MlpPolicy [256, 256], obs dim {dim}"
    return (lambda k: model.train(gradient_steps=k, batch_size=BATCH)), note


def dppo_update(base: Any, slots: int, device: str) -> tuple[Callable[[int], None], int]:
    """One DPPO update (its baselines/dppo.toml epochs and minibatches) on 400 collected env steps."""
    agent = DPPOAgent(base, DPPOConfig.from_toml(), seed=0, device=device)
    rng = np.random.default_rng(0)
    n = 400
    obs, _ = obs_to_torch(random_obs(rng, n, slots))
    nxt, _ = obs_to_torch(random_obs(rng, n, slots))
    _, chain, _ = agent.sample_chain({k: v.to(device) for k, v in obs.items()}, agent.cfg.eta)
    end = torch.zeros(n)
    end[39::40] = 1.0
    ro = Rollouts(obs=obs, chain=chain.cpu(), reward=torch.as_tensor(rng.normal(size=n), dtype=torch.float32),
                  next_obs=nxt, terminated=end.clone(), end=end)
    state = copy.deepcopy(agent.state_dict())

    def run(k: int) -> None:
        for _ in range(k):
            agent.load_state_dict(state)  # the same update every time (no KL early stop drift)
            agent.update(ro)
    return run, n


def bf16_drift(base: Any, slots: int) -> dict[str, float]:
    """Diagnostics of 10 DSRL updates under bfloat16 autocast against float32, same seeds/batches."""
    out: dict[str, list[float]] = {}
    infos = {}
    for mode in ("float32", "bfloat16"):
        agent = DSRLAgent(copy.deepcopy(base), DSRLConfig.from_toml(), seed=0)
        rb = filled_replay(np.random.default_rng(5), slots)
        rng = np.random.default_rng(6)
        rows = []
        for _ in range(10):
            batch = rb.sample(BATCH, rng)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=mode == "bfloat16"):
                rows.append(agent.update(batch))
        infos[mode] = rows
    for key in ("critic_loss", "noise_critic_loss", "actor_loss", "q_mean"):
        a = np.array([r[key] for r in infos["float32"]])
        b = np.array([r[key] for r in infos["bfloat16"]])
        out[key] = [float(np.max(np.abs(a - b) / np.maximum(np.abs(a), 1e-8)))]
    return {f"max_rel_diff_{k}": round(v[0], 5) for k, v in out.items()}


def threads_child(threads: int, repeats: int, updates: int) -> None:
    """One child process: SB3 SAC and DSRL at N = 15 with `threads` torch threads; prints JSON."""
    torch.set_num_threads(threads)
    tune_allocator()
    base, _ = shipped_base()
    slots = TASK_SLOTS["circle15"]
    rng = np.random.default_rng(0)
    sb3, _ = sb3_sac(slots, "cpu", rng)
    dsrl = replay_updates(DSRLAgent(base, DSRLConfig.from_toml(), seed=0), filled_replay(rng, slots))
    cases = {"sb3_sac_circle15": sb3, "dsrl_circle15": dsrl}
    for fn in cases.values():
        fn(2)
    out: dict[str, dict[str, list[float]]] = {"cpu": {c: [] for c in cases}, "wall": {c: [] for c in cases}}
    for _ in range(repeats):
        for name, fn in cases.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn(updates)
            out["wall"][name].append(updates / (time.perf_counter() - t0))
            out["cpu"][name].append(updates / (time.process_time() - c0))
    print(json.dumps(out))


def thread_comparison(rounds: int, repeats: int, updates: int) -> dict[str, Any]:
    """1 vs 2 torch threads, each in fresh child processes, alternated `rounds` times; medians."""
    import subprocess

    runs: dict[str, dict[str, dict[str, list[float]]]] = {}
    for _ in range(rounds):
        for threads in (1, 2):
            proc = subprocess.run([sys.executable, __file__, "--threads-child", str(threads),
                                   "--repeats", str(repeats), "--updates", str(updates)],
                                  capture_output=True, text=True, timeout=1800, check=True)
            child = json.loads(proc.stdout.strip().splitlines()[-1])
            mine = runs.setdefault(str(threads), {"cpu": {}, "wall": {}})
            for clock, table in child.items():
                for name, values in table.items():
                    mine[clock].setdefault(name, []).extend(values)
    return {t: {clock: {n: round(statistics.median(v), 3) for n, v in table.items()}
                for clock, table in r.items()} for t, r in runs.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--updates", type=int, default=4, help="updates per timed repeat")
    ap.add_argument("--device", default="auto", help="GPU rows are added when this resolves to CUDA")
    ap.add_argument("--no-bf16", action="store_true", help="skip the bfloat16 autocast rows")
    ap.add_argument("--thread-rounds", type=int, default=2, help="child processes per thread count")
    ap.add_argument("--threads-child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "updates.json")
    args = ap.parse_args()
    if args.threads_child is not None:
        return threads_child(args.threads_child, args.repeats, args.updates)
    torch.set_num_threads(1)
    tune_allocator()
    gpu = resolve_device(args.device)
    base, base_note = shipped_base()
    k = args.updates

    # phase -> {case: (fn, updates per repeat, samples per update)}; a phase sets threads/allocator
    phases: dict[str, dict[str, tuple[Callable[[int], None], int, int]]] = {"1thread": {}}
    notes: dict[str, str] = {}
    for task, slots in TASK_SLOTS.items():
        rng = np.random.default_rng(0)
        sb3, notes[f"sb3_sac_{task}"] = sb3_sac(slots, "cpu", rng)
        dsrl = DSRLAgent(copy.deepcopy(base), DSRLConfig.from_toml(), seed=0)
        cached = DSRLAgent(copy.deepcopy(base), DSRLConfig.from_toml(), seed=0, cache_base_features=True)
        res = ResidualAgent(copy.deepcopy(base), ResidualConfig.from_toml(), seed=0)
        pd = PolicyDecoratorAgent(copy.deepcopy(base), PolicyDecoratorConfig.from_toml(), seed=0)
        phases["1thread"] |= {
            f"sb3_sac_{task}": (sb3, k, 1),
            f"dsrl_{task}": (replay_updates(dsrl, filled_replay(rng, slots)), k, 1),
            f"dsrl_cached_{task}": (replay_updates(cached, filled_replay(rng, slots, cached)), k, 1),
            f"residual_{task}": (replay_updates(res, filled_replay(rng, slots, res)), k, 1),
            f"policy_decorator_{task}": (replay_updates(pd, filled_replay(rng, slots, pd)), k, 1),
        }
        if task == "circle15":
            rb = filled_replay(rng, slots)
            phases["1thread"] |= {
                f"sac_gatv2_{task}": (replay_updates(SACAgent(SACConfig.from_toml()), rb), k, 1),
                f"qsm_gatv2_{task}": (replay_updates(QSMAgent(QSMConfig.from_toml()), rb), k, 1),
            }
            dppo, n = dppo_update(copy.deepcopy(base), slots, "cpu")
            phases["1thread"][f"dppo_{task}"] = (dppo, 1, n)
            if not args.no_bf16:
                bf = DSRLAgent(copy.deepcopy(base), DSRLConfig.from_toml(), seed=0)
                run_bf = replay_updates(bf, filled_replay(rng, slots))

                def bf16(k: int, run=run_bf) -> None:  # noqa: ANN001
                    with torch.autocast("cpu", dtype=torch.bfloat16):
                        run(k)
                phases["1thread"][f"dsrl_bf16_{task}"] = (bf16, max(1, k // 2), 1)
            # the same learners with glibc's default allocator
            phases["default_allocator"] = {f"sb3_sac_{task}": phases["1thread"][f"sb3_sac_{task}"],
                                           f"dsrl_{task}": phases["1thread"][f"dsrl_{task}"]}
            if gpu.type == "cuda":
                g_sb3, _ = sb3_sac(slots, str(gpu), np.random.default_rng(0))
                g_dsrl = DSRLAgent(copy.deepcopy(base), DSRLConfig.from_toml(), seed=0, device=gpu)
                g_cached = DSRLAgent(copy.deepcopy(base), DSRLConfig.from_toml(), seed=0,
                                     device=gpu, cache_base_features=True)

                def synced(fn: Callable[[int], None]) -> Callable[[int], None]:
                    def run(k: int) -> None:
                        fn(k)
                        torch.cuda.synchronize(gpu)
                    return run
                phases["cuda"] = {
                    f"sb3_sac_{task}": (synced(g_sb3), k, 1),
                    f"dsrl_{task}": (synced(replay_updates(g_dsrl, filled_replay(rng, slots))), k, 1),
                    f"dsrl_cached_{task}": (synced(replay_updates(
                        g_cached, filled_replay(rng, slots, g_cached))), k, 1),
                }

    def enter(phase: str) -> None:
        tune_allocator(phase != "default_allocator")

    for phase, cases in phases.items():  # warm-up (allocator, caches, CUDA context)
        enter(phase)
        for fn, kk, _ in cases.values():
            fn(max(1, kk // 4))
    cpu: dict[str, dict[str, list[float]]] = {p: {c: [] for c in cs} for p, cs in phases.items()}
    wall: dict[str, dict[str, list[float]]] = {p: {c: [] for c in cs} for p, cs in phases.items()}
    for _ in range(args.repeats):
        for phase, cases in phases.items():
            enter(phase)
            for name, (fn, kk, _) in cases.items():
                t0, c0 = time.perf_counter(), time.process_time()
                fn(kk)
                wall[phase][name].append(kk / (time.perf_counter() - t0))
                cpu[phase][name].append(kk / (time.process_time() - c0))
    enter("1thread")

    def med(d: dict[str, list[float]]) -> dict[str, float]:
        return {n: round(statistics.median(v), 3) for n, v in d.items()}

    result: dict[str, Any] = {
        "setup": {
            "batch_size": BATCH, "replay_fill": FILL, "task_slots": TASK_SLOTS, "base": base_note,
            "torch": torch.__version__, "python": platform.python_version(),
            "cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "load_average_1min_at_end": os.getloadavg()[0], "repeats": args.repeats,
            "updates_per_repeat": {p: {c: kk for c, (_, kk, _) in cs.items()} for p, cs in phases.items()},
            "includes_replay_sampling": True, "reference": notes,
            "devices": {"cpu": "cpu", **({"cuda": device_name(gpu)} if gpu.type == "cuda" else {})},
            "phases": {"1thread": "1 torch thread, tune_allocator() (what adapt uses)",
                       "default_allocator": "glibc defaults, 1 thread",
                       "cuda": "the GPU (synchronised after each timed block)",
                       "threads": "child processes, 1 and 2 torch threads alternated, circle15"},
            "note": "shared machine: compare ratios within a phase and a run, not absolute numbers",
        },
        "updates_per_s_cpu_median": {p: med(v) for p, v in cpu.items()},
        "updates_per_s_wall_median": {p: med(v) for p, v in wall.items()},
    }
    samples = {p: {c: s for c, (_, _, s) in cs.items()} for p, cs in phases.items()}
    result["dppo_env_samples_per_s_of_update_cpu"] = {
        p: {c: round(v * samples[p][c], 1) for c, v in med(cpu[p]).items() if c.startswith("dppo")}
        for p in phases if any(c.startswith("dppo") for c in phases[p])}
    ratios: dict[str, Any] = {}
    for p in phases:
        for clock, table in (("cpu", result["updates_per_s_cpu_median"][p]),
                             ("wall", result["updates_per_s_wall_median"][p])):
            for name, v in table.items():
                task = name.rsplit("_", 1)[-1]
                ref = table.get(f"sb3_sac_{task}")
                if ref and not name.startswith(("sb3", "dppo")):
                    ratios.setdefault(p, {}).setdefault(clock, {})[name] = round(v / ref, 3)
    result["ratio_vs_sb3_sac_same_phase"] = ratios
    c1 = result["updates_per_s_cpu_median"]["1thread"]
    w1 = result["updates_per_s_wall_median"]["1thread"]
    cd = result["updates_per_s_cpu_median"]["default_allocator"]
    threads = thread_comparison(args.thread_rounds, args.repeats, args.updates)
    result["threads"] = threads
    result["speedups"] = {
        "two_threads_wall": {n: round(threads["2"]["wall"][n] / threads["1"]["wall"][n], 3)
                             for n in threads["1"]["wall"]},
        "two_threads_cpu_efficiency": {n: round(threads["2"]["cpu"][n] / threads["1"]["cpu"][n], 3)
                                       for n in threads["1"]["cpu"]},
        "tuned_allocator_cpu": {n: round(c1[n] / cd[n], 3) for n in cd},
        "base_feature_cache_cpu": {t: round(c1[f"dsrl_cached_{t}"] / c1[f"dsrl_{t}"], 3) for t in TASK_SLOTS},
    }
    if "dsrl_bf16_circle15" in c1:
        result["speedups"]["bf16_autocast_cpu"] = round(c1["dsrl_bf16_circle15"] / c1["dsrl_circle15"], 3)
        result["bf16_drift_vs_float32_10_updates"] = bf16_drift(base, TASK_SLOTS["circle15"])
    if "cuda" in phases:
        cg = result["updates_per_s_wall_median"]["cuda"]
        result["speedups"]["cuda_vs_cpu_1thread_wall"] = {n: round(cg[n] / w1[n], 3) for n in cg}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: result[k] for k in ("ratio_vs_sb3_sac_same_phase", "speedups")}, indent=2))


if __name__ == "__main__":
    main()
