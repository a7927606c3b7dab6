"""How fast a HITL episode runs: in process, and over DDS against a time-scaled stand-in.

The shipped base policy drives `HitlEnv` (Corridor5KeepLeft, the paper's HITL task) on seeds
2000..: 20 episodes in process (the stand-in stepped on a simulated clock, as fast as the CPU
allows; also the base's outcomes on the HITL task), then a few over DDS against
`socnav-mj hitl standin --time-scale S` for each S. Per
setting: link seconds per wall second over the episodes and their drive-backs, the command
latency on the link clock (tick -> command sent: the policy's inference x S), the lateness of
the control ticks, odometry age, overruns (a command more than one period late: a fault), and
the stand-in's achieved scale and slips. Also: the wall time the paper's experiment (500
episodes, each with its paired base episode and both drive-backs) would take at that speed.

    python benchmarks/bench_hitl_timescale.py [--episodes 4] [--in-process-episodes 20]
        [--scales 5 10 20]

Writes benchmarks/results/hitl_timescale.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.eval.rollout import run_episode  # noqa: E402
from socnav_mj.hitl.env import HitlEnv  # noqa: E402
from socnav_mj.hitl.safety import SignalLatch  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "hitl_timescale.json"
PAPER_EPISODES = 500


def episodes(env: HitlEnv, policy, n: int) -> dict:
    """n episodes of `policy`; link and wall time, latencies and faults over them."""
    link = env.link
    lat, late, age, faults, steps = [], [], [], [], 0
    t_link, t_wall = link.now(), time.perf_counter()
    outcomes = []
    for seed in range(2000, 2000 + n):
        ep = run_episode(env, policy, seed)
        timing = env._timing
        lat += timing.cmd_latency
        late += timing.tick_late
        age += timing.odom_age
        steps += ep.steps
        if env._fault is not None:
            faults.append(env._fault.reason)
        outcomes.append("success" if ep.success else "collision" if ep.collision
                        else "timeout" if ep.timeout else "left_area" if env._left_area
                        else env._fault.reason if env._fault is not None else "?")
    link_s, wall_s = link.now() - t_link, time.perf_counter() - t_wall

    def stats(v: list[float]) -> dict:
        a = np.asarray(v) if v else np.zeros(1)
        return {"p50": round(float(np.percentile(a, 50)), 4),
                "p95": round(float(np.percentile(a, 95)), 4), "max": round(float(a.max()), 4)}

    return {
        "episodes": n, "steps": steps, "outcomes": outcomes, "faults": faults,
        "link_s": round(link_s, 2), "wall_s": round(wall_s, 2),
        "link_per_wall": round(link_s / wall_s, 2),
        "wall_per_episode_s": round(wall_s / n, 2),
        "cmd_latency_link_s": stats(lat), "tick_late_link_s": stats(late),
        "odom_age_link_s": stats(age),
        "link_s_per_episode": round(link_s / n, 2),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=4, help="episodes per DDS time scale")
    parser.add_argument("--in-process-episodes", type=int, default=20)
    parser.add_argument("--scales", type=float, nargs="+", default=[5.0, 10.0, 20.0])
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from socnav_mj.hitl.dds import DdsConfig, DdsLink
    from socnav_mj.policies import load_base_policy

    policy = load_base_policy(None)
    result = {"command": "python benchmarks/bench_hitl_timescale.py " + " ".join(sys.argv[1:]),
              "machine": platform.machine(), "cpus": os.cpu_count(),
              "load_average_start": os.getloadavg(), "task": "Corridor5KeepLeft",
              "policy": "shipped base (base_qsm_multiseed)"}
    env = HitlEnv("Corridor5KeepLeft", signals=SignalLatch())
    run_episode(env, policy, 1999)  # warm-up (first calls), not counted
    result["in_process"] = episodes(env, policy, args.in_process_episodes)
    print(json.dumps(result["in_process"]), flush=True)
    # the paper's experiment: 500 training episodes, each with its paired base episode, each
    # episode with its drive-back; its length from the in-process episodes (a larger sample)
    per_pair = 2 * result["in_process"]["link_s_per_episode"]
    env.close()
    result["dds"] = []
    for k, scale in enumerate(args.scales):
        domain = 90 + k
        proc = subprocess.Popen(
            [sys.executable, "-m", "socnav_mj.cli", "hitl", "standin", "--time-scale", str(scale),
             "--domain-id", str(domain), "--json"], cwd=ROOT, stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL, text=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
        link = DdsLink(DdsConfig(domain_id=domain))
        latch = SignalLatch()
        try:
            link.wait_for_base(timeout_wall=60)
            env = HitlEnv("Corridor5KeepLeft", link=link, signals=latch)
            run_episode(env, policy, 1999)
            row = {"time_scale": scale, **episodes(env, policy, args.episodes)}
        finally:
            latch.uninstall()
            link.close()
            proc.send_signal(signal.SIGTERM)
            out, _ = proc.communicate(timeout=60)
        standin = json.loads(out.strip().splitlines()[-1])
        row["standin"] = {k: standin[k] for k in ("achieved_scale", "slips", "max_lag_wall_s",
                                                  "watchdog_trips")}
        row["paper_500_episode_pairs_h"] = round(
            PAPER_EPISODES * per_pair / row["link_per_wall"] / 3600, 2)
        result["dds"].append(row)
        print(json.dumps(row), flush=True)
    result["in_process"]["paper_500_episode_pairs_h"] = round(
        PAPER_EPISODES * per_pair / result["in_process"]["link_per_wall"] / 3600, 2)
    result["load_average_end"] = os.getloadavg()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {OUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
