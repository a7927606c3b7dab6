"""CrowdNav sanity check: CrowdNav's ORCA robot on a 5-pedestrian circle crossing, 500 test seeds.

    python experiments/crowdnav_check.py > results/crowdnav_check_orca_circle5.json

Both task versions: v0 (navground's ORCA crowd, batched layouts) and v1 (CrowdNav-exact ORCA and
CrowdNav's test cases: seed s is CrowdNav's test case s - 1000).

CrowdNav's paper (Chen et al., ICRA 2019, Table I) lists ORCA with an invisible robot at success
0.43, collision 0.57, time 10.86 s, as we recall it; our reference notes could not confirm the
table from public copies, so it is printed as unverified.
"""

from __future__ import annotations

import json

import gymnasium

import socnav_mj  # noqa: F401
from socnav_mj.eval import TEST_SEEDS, evaluate
from socnav_mj.policies import make_policy


def main() -> None:
    out = {}
    for version in (0, 1):
        for visible in (False, True):
            def factory(visible=visible, version=version):
                return gymnasium.make(f"socnav_mj/Circle15-v{version}", robot="holonomic",
                                      num_pedestrians=5, robot_visible=visible)

            env = factory()
            policy = make_policy("orca", env)
            env.close()
            summary, _ = evaluate(factory, policy, TEST_SEEDS, progress=False)
            key = "visible" if visible else "invisible"
            out[key if version == 0 else f"v1_{key}"] = summary  # v0 keys as first committed
    out["command"] = "python experiments/crowdnav_check.py"
    out["crowdnav_paper_orca_invisible_5_humans_unverified"] = {
        "success_rate": 0.43, "collision_rate": 0.57, "nav_time": 10.86}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
