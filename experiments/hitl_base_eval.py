"""The shipped base policy on the HITL task, against the simulated task at the base's speed.

The same training seeds (2000..) on Corridor5KeepLeft-v0 and Corridor5KeepRight-v0 (the crowd the
base was trained on), the mecanum rover with the `hitl_base` profile (0.5 m/s, 0.05 s delay):
- simulated: `SocNavEnv` with the pedestrians at 1 m/s (the simulated task) and at 0.5 m/s;
- HITL: `HitlEnv` on the in-process stand-in at the shipped settings (`baselines/hitl.toml`: scale
  3/4, pedestrians at the robot's 0.5 m/s, 45 s episodes) and with the pedestrians at 1 m/s in
  30 s episodes (the simulated task's crowd and time limit).

    python experiments/hitl_base_eval.py [--episodes 50]

Writes results/hitl/base_on_hitl.json (docs/hitl.md quotes it).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.eval.rollout import run_episode  # noqa: E402
from socnav_mj.gym import SocNavEnv  # noqa: E402
from socnav_mj.hitl.env import HitlEnv  # noqa: E402
from socnav_mj.hitl.safety import SignalLatch  # noqa: E402
from socnav_mj.hitl.settings import load_settings  # noqa: E402

OUT = ROOT / "results" / "hitl" / "base_on_hitl.json"


def summary(episodes, env=None) -> dict:
    n = len(episodes)
    ok = [e for e in episodes if e.success]
    return {"episodes": n, "success": round(sum(e.success for e in episodes) / n, 3),
            "collision": round(sum(e.collision for e in episodes) / n, 3),
            "timeout": round(sum(e.timeout for e in episodes) / n, 3),
            "nav_time": round(float(np.mean([e.nav_time for e in ok])), 2) if ok else None,
            "return": round(float(np.mean([e.ret for e in episodes])), 3),
            "violation_rate": round(sum(e.violation_steps for e in episodes)
                                    / max(sum(e.steps for e in episodes), 1), 3)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=50)
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from socnav_mj.policies import load_base_policy

    policy = load_base_policy(None)
    settings = load_settings()
    seeds = range(2000, 2000 + args.episodes)
    rows = []
    t0 = time.perf_counter()
    for task in ("Corridor5KeepLeft-v0", "Corridor5KeepRight-v0"):
        for speed in (1.0, settings.crowd.pedestrian_speed):
            env = SocNavEnv(task, robot="mecanum", dynamics="hitl_base", pedestrian_speed=speed)
            rows.append({"task": task, "env": f"simulated, hitl_base, pedestrians {speed:g} m/s",
                         **summary([run_episode(env, policy, s) for s in seeds])})
            print(json.dumps(rows[-1]), flush=True)
        simulated_crowd = dataclasses.replace(
            settings, crowd=dataclasses.replace(settings.crowd, pedestrian_speed=1.0),
            experiment=dataclasses.replace(settings.experiment, time_limit=30.0))
        for label, st in (("shipped settings", settings),
                          ("pedestrians 1 m/s, 30 s", simulated_crowd)):
            env = HitlEnv(task, settings=st, signals=SignalLatch())
            eps = [run_episode(env, policy, s) for s in seeds]
            left = sum(1 for e in eps if not (e.success or e.collision or e.timeout))
            rows.append({"task": task, "env": f"HITL, in-process stand-in, {label}",
                         **summary(eps), "left_area": round(left / len(eps), 3)})
            print(json.dumps(rows[-1]), flush=True)
    result = {"command": "python experiments/hitl_base_eval.py --episodes " + str(args.episodes),
              "policy": "shipped base (assets/policies/base_qsm_multiseed.pt)",
              "seeds": [seeds[0], seeds[-1]], "rows": rows,
              "wall_s": round(time.perf_counter() - t0, 1), "load_average": os.getloadavg()}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {OUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
