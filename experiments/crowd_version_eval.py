"""Which of v1's two changes moves a policy's Circle15 numbers: the crowd or the layouts?

v1 differs from v0 in the pedestrians (CrowdNav-exact ORCA instead of navground's) and in the
Circle15 layouts (CrowdNav's test cases instead of the batched draws). This evaluates a policy on
the 500 test seeds for all four combinations, through the same `evaluate` path as
`socnav-mj evaluate`, by overriding the crowd of each version:

    python experiments/crowd_version_eval.py [--policy orca] [--robot holonomic]

Writes results/crowd/circle15_<policy>_<robot>_crowd_x_layout.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.cli import _load_policy  # noqa: E402
from socnav_mj.eval import suite_seeds  # noqa: E402
from socnav_mj.eval.rollout import episode_seeded, evaluate  # noqa: E402
from socnav_mj.gym import SocNavEnv  # noqa: E402

#: (task id, crowd override) -> what it combines
COMBOS = {
    "v0 (navground crowd, batched layouts)": ("Circle15-v0", None),
    "v0 layouts + CrowdNav crowd": ("Circle15-v0", "orca"),
    "v1 layouts + navground crowd": ("Circle15-v1", "orca_navground"),
    "v1 (CrowdNav crowd, CrowdNav layouts)": ("Circle15-v1", None),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="orca")
    ap.add_argument("--robot", default="holonomic")
    ap.add_argument("--episodes", type=int, default=None, help="first N test seeds (all 500)")
    args = ap.parse_args()
    seeds = suite_seeds("test", args.episodes)
    out: dict = {"command": " ".join(["python experiments/crowd_version_eval.py", *sys.argv[1:]]),
                 "policy": args.policy, "robot": args.robot, "seeds": [seeds[0], seeds[-1]],
                 "combinations": {}}
    for label, (task, crowd) in COMBOS.items():
        overrides = {"robot": args.robot, **({"crowd": crowd} if crowd else {})}
        env = SocNavEnv(task=task, **overrides)
        policy = _load_policy(args.policy, env)
        env.close()
        t0 = time.perf_counter()
        summary, _ = evaluate(lambda t=task, o=overrides: SocNavEnv(task=t, **o),
                              episode_seeded(policy), seeds, progress=False)
        summary["wall_s"] = round(time.perf_counter() - t0, 1)
        out["combinations"][label] = {"task": task, "crowd": crowd, **summary}
        print(f"{label}: success {summary['success_rate']:.3f} collision "
              f"{summary['collision_rate']:.3f} nav_time {summary['nav_time']}")
    path = ROOT / "results" / "crowd" / f"circle15_{args.policy}_{args.robot}_crowd_x_layout.json"
    path.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
