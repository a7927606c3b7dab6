"""Cost of one crowd step: `socnav_mj.crowd.orca` against navground, same crowds, same process.

For circle crossing with 15 pedestrians and square crossing with 30 (the task generators,
test seeds), each episode of 60 steps (15 s at 0.25 s) is run three ways, interleaved so the
shared machine's load hits all alike:
  - `orca`: CrowdNav's human loop with `OrcaCrowd` (numpy preferred velocity, the compiled
    (numba) ORCA solve, p += v dt in numpy);
  - `orca_advance`: the same human step as one compiled call (`OrcaCrowd.advance`, the step the
    tasks' v1 crowd takes; bit-identical to `orca`);
  - `orca_numpy`: the same loop with the numpy reference solver (`backend="numpy"`);
  - `navground_crowd`: `socnav_mj.crowd.Crowd.step` (navground's world update plus reading the
    state back and re-targeting pedestrians near their goals: the v0 crowd's step);
  - `navground_update`: the bare `world.update(dt)` inside it (navground's C++ loop only).
Medians over repeats of the per-step CPU time are reported, with the ratios of `orca` to both.
The numba compile cost is measured in fresh processes: the first `OrcaCrowd.step` with an empty
cache (compiling) and again with the cache that run wrote (loading), numba's import included
(the kernel module is imported on the first compiled step).

    python benchmarks/bench_crowd.py [--episodes 10] [--repeats 7]

Writes benchmarks/results/crowd.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.crowd.orca import OrcaCrowd, preferred_velocities  # noqa: E402
from socnav_mj.crowd.pedestrians import Crowd  # noqa: E402
from socnav_mj.crowd.scenarios import generate  # noqa: E402

DT = 0.25
STEPS = 60
CLOCK = time.process_time
CROWDS = {"circle15": ("circle", 15), "square30": ("square", 30)}


def time_orca(orca: OrcaCrowd, starts: np.ndarray, goals: np.ndarray) -> float:
    """Seconds per step of CrowdNav's human loop on (N, 2) arrays, as `Crowd` would run it."""
    p, v = starts.copy(), np.zeros_like(starts)
    t0 = CLOCK()
    for _ in range(STEPS):
        v = orca.step(p, v, preferred_velocities(p, goals), DT)
        p = p + v * DT
    return (CLOCK() - t0) / STEPS


def time_advance(orca: OrcaCrowd, starts: np.ndarray, goals: np.ndarray) -> float:
    """Seconds per step of the same loop through `OrcaCrowd.advance` (one compiled call)."""
    p, v = starts.copy(), np.zeros_like(starts)
    t0 = CLOCK()
    for _ in range(STEPS):
        p, v = orca.advance(p, v, goals, DT)
    return (CLOCK() - t0) / STEPS


def time_navground(crowd: Crowd, starts: np.ndarray, goals: np.ndarray,
                   steps: int = STEPS) -> tuple[float, float]:
    """(seconds per `Crowd.step`, seconds per bare `world.update` within the same episode of
    `steps` steps). benchmarks/bench_env.py uses it as navground's own loop of a task's crowd."""
    crowd.reset(starts, goals)
    t0 = CLOCK()
    for _ in range(steps):
        crowd.step(DT)
    full = (CLOCK() - t0) / steps
    crowd.reset(starts, goals)
    world = crowd._world  # the navground world Crowd.step advances
    t0 = CLOCK()
    for _ in range(steps):
        world.update(DT)
    return full, (CLOCK() - t0) / steps


FIRST_CALL = """
import time
import numpy as np
from socnav_mj.crowd.orca import OrcaCrowd
p = np.random.default_rng(0).uniform(-4, 4, (15, 2))
t0 = time.perf_counter()
OrcaCrowd().step(p, np.zeros_like(p), -p / 4, 0.25)
print(time.perf_counter() - t0)
"""


def first_call_seconds() -> dict[str, float]:
    """Wall seconds of the first compiled step in a new process: empty cache, then cached."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": str(ROOT)}
        runs = [float(subprocess.run([sys.executable, "-c", FIRST_CALL], env=env, check=True,
                                     capture_output=True, text=True).stdout) for _ in range(2)]
    return {"compile": round(runs[0], 2), "cached": round(runs[1], 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "crowd.json")
    args = ap.parse_args()
    out: dict = {
        "command": " ".join(["python benchmarks/bench_crowd.py", *sys.argv[1:]]),
        "load_average_1min": round(os.getloadavg()[0], 1),
        "clock": "process CPU time",
        "machine": f"{platform.processor() or platform.machine()}, Python {platform.python_version()}",
        "dt": DT,
        "steps_per_episode": STEPS,
        "crowds": {},
    }
    for name, (kind, n) in CROWDS.items():
        layouts = [generate(kind, np.random.RandomState(1000 + e), n) for e in range(args.episodes)]
        orca, orca_np = OrcaCrowd(), OrcaCrowd(backend="numpy")
        crowd = Crowd(model="orca_navground")
        time_orca(orca, layouts[0].ped_starts, layouts[0].ped_goals)  # compile or load the kernel
        time_advance(orca, layouts[0].ped_starts, layouts[0].ped_goals)
        samples: dict[str, list[float]] = {
            "orca": [], "orca_advance": [], "orca_numpy": [], "navground_crowd": [],
            "navground_update": []}
        for _ in range(args.repeats):
            per = {key: [] for key in samples}
            for sc in layouts:
                per["orca"].append(time_orca(orca, sc.ped_starts, sc.ped_goals))
                per["orca_advance"].append(time_advance(orca, sc.ped_starts, sc.ped_goals))
                per["orca_numpy"].append(time_orca(orca_np, sc.ped_starts, sc.ped_goals))
                full, update = time_navground(crowd, sc.ped_starts, sc.ped_goals)
                per["navground_crowd"].append(full)
                per["navground_update"].append(update)
            for key, values in per.items():
                samples[key].append(float(np.mean(values)))
        us = {key: statistics.median(values) * 1e6 for key, values in samples.items()}
        out["crowds"][name] = {
            "pedestrians": n,
            "us_per_step": {key: round(value, 1) for key, value in us.items()},
            "orca_vs_navground_crowd": round(us["orca"] / us["navground_crowd"], 2),
            "orca_vs_navground_update": round(us["orca"] / us["navground_update"], 2),
            "orca_advance_vs_navground_update": round(us["orca_advance"] / us["navground_update"],
                                                      2),
            "orca_numpy_vs_navground_update": round(us["orca_numpy"] / us["navground_update"], 2),
        }
        row = out["crowds"][name]
        print(f"{name}: orca {us['orca']:.0f} us/step (advance {us['orca_advance']:.0f} us), "
              f"Crowd.step {us['navground_crowd']:.0f} us, "
              f"world.update {us['navground_update']:.0f} us -> x{row['orca_vs_navground_crowd']} "
              f"vs Crowd.step, x{row['orca_vs_navground_update']} vs world.update")
    out["numba_first_call_s"] = first_call_seconds()
    print(f"first compiled step in a new process: {out['numba_first_call_s']}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
