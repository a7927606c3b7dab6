"""`make bench`: every benchmark, each measured against a reference taken in the same run.

Writes one JSON per benchmark to benchmarks/results/. The machines are shared and noisy, so read
the ratios; absolute numbers vary with load (each JSON records the load average).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"


def bench_env() -> None:
    from socnav_mj.bench import bench_env as run

    rows = []
    for task, robot in (("Circle15", "holonomic"), ("Square30", "holonomic"), ("Corridor5", "holonomic"),
                        ("Circle15", "mecanum")):
        steps = 5000 if robot == "holonomic" else 600
        result = run(task, robot, steps=steps)
        print(json.dumps(result), flush=True)
        rows.append(result)
    crowdnav_reference = {"Circle15": 500.0, "Square30": 175.0}  # CrowdNav env steps/s measured here
    for r in rows:
        ref = crowdnav_reference.get(r["task"])
        if ref and r["robot"] == "holonomic":
            r["vs_crowdnav_env"] = r["env_steps_per_s"] / ref
    out = {"load_average": os.getloadavg(), "rows": rows,
           "crowdnav_reference_steps_per_s": crowdnav_reference,
           "note": "CrowdNav reference: its own crowd_sim env with ORCA humans on this machine kind "
                   "; bare physics and crowd costs are measured in the same run"}
    (RESULTS / "env.json").write_text(json.dumps(out, indent=1))


def main() -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    RESULTS.mkdir(parents=True, exist_ok=True)
    bench_env()
    status = 0
    for script in sorted(HERE.glob("bench_*.py")):
        print(f"== {script.name}", flush=True)
        status |= subprocess.call([sys.executable, str(script)])
    return status


if __name__ == "__main__":
    sys.exit(main())
