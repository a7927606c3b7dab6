"""How closely each crowd model moves pedestrians as CrowdNav does, on CrowdNav's own recordings.

Every case of tests/data/crowdnav_{circle15,square30}_cases200-249.npz (CrowdNav crowd_sim +
python-rvo2, the robot invisible) is replayed from the humans' starts and goals for the recorded
60 steps through
  - `Crowd v0`: the crowd a v0 task builds (`socnav_mj.crowd.Crowd`, model "orca_navground":
    navground's ORCA, CrowdNav settings), reset and stepped exactly as a task does it;
  - `Crowd v1`: the crowd a v1 task builds (model "orca": `OrcaCrowd`'s compiled step);
  - `OrcaCrowd (numpy)`: `socnav_mj.crowd.orca.OrcaCrowd` with the numpy reference solver;
and compared with the recording: position deviation (mean, median, 90th percentile, max over
every human and instant after the start), mean speed, goal reach (within 0.3 m at some
instant), the share of instants with some pair closer than 0.6 m, the smallest distance.

    python experiments/crowdnav_equivalence.py

Writes results/crowd/crowdnav_equivalence.json and .md.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.crowd.orca import OrcaCrowd, crowd_statistics, deviation_statistics  # noqa: E402
from socnav_mj.crowd.pedestrians import Crowd  # noqa: E402
from socnav_mj.suite import load_config, make_task  # noqa: E402

DATA = ROOT / "tests" / "data"
OUT = ROOT / "results" / "crowd"
RECORDINGS = {
    "circle15": "crowdnav_circle15_cases200-249.npz",
    "square30": "crowdnav_square30_cases200-249.npz",
}
TASKS = {"circle15": "Circle15", "square30": "Square30"}


def task_crowd(task: str) -> Crowd:
    """The crowd a task builds (its version's model and the task's pedestrian radius)."""
    return make_task(load_config(task, robot="holonomic"), random=0)[1].crowd


def replay_crowd(crowd: Crowd, starts: np.ndarray, goals: np.ndarray, steps: int,
                 dt: float) -> np.ndarray:
    """Positions (steps + 1, N, 2) from a task's crowd, reset and stepped as the task does."""
    crowd.reset(starts, goals)
    out = [crowd.positions.copy()]
    for _ in range(steps):
        crowd.step(dt)
        out.append(crowd.positions.copy())
    return np.stack(out)


def main() -> None:
    results: dict = {"command": "python experiments/crowdnav_equivalence.py", "recordings": {}}
    lines = [
        "| recording | model | mean dev (m) | median dev (m) | p90 dev (m) | max dev (m) | "
        "mean speed (m/s) | goal reach | steps with a pair < 0.6 m | smallest distance (m) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, file in RECORDINGS.items():
        rec = np.load(DATA / file)
        dt, radius, v_pref = float(rec["dt"]), float(rec["radius"]), float(rec["v_pref"])
        crowdnav = rec["humans"].astype(np.float64)
        steps = crowdnav.shape[1] - 1
        orca = OrcaCrowd(radius=radius, v_pref=v_pref, backend="numpy")
        cases = list(zip(rec["starts"], rec["goals"], strict=True))
        crowds = {f"Crowd {v} ({TASKS[name]}-{v})": task_crowd(f"{TASKS[name]}-{v}")
                  for v in ("v0", "v1")}
        for crowd in crowds.values():
            assert crowd.ped_radius == radius and crowd.v_pref == v_pref
        models = {
            "CrowdNav (recorded)": crowdnav,
            **{label: np.stack([replay_crowd(crowd, s, g, steps, dt) for s, g in cases])
               for label, crowd in crowds.items()},
            "OrcaCrowd (numpy)": np.stack([orca.simulate(s, g, steps, dt) for s, g in cases]),
        }
        entry = {"cases": len(cases), "humans": int(crowdnav.shape[2]), "steps": steps,
                 "dt": dt, "models": {}}
        for model, positions in models.items():
            row = {"deviation_m": deviation_statistics(positions, crowdnav),
                   **crowd_statistics(positions, rec["goals"], dt)}
            entry["models"][model] = row
            dev = row["deviation_m"]
            lines.append(
                f"| {name} | {model} | {dev['mean']:.4f} | {dev['median']:.2g} | "
                f"{dev['p90']:.2g} | {dev['max']:.2f} | {row['mean_speed']:.3f} | "
                f"{100 * row['goal_reach']:.1f} % | {100 * row['close_pair_share']:.2f} % | "
                f"{row['min_distance']:.3f} |")
        results["recordings"][name] = entry
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "crowdnav_equivalence.json").write_text(json.dumps(results, indent=1) + "\n")
    table = "\n".join(lines)
    (OUT / "crowdnav_equivalence.md").write_text(
        "# Crowd models against CrowdNav's recorded crowds\n\n"
        f"Produced by `{results['command']}` (deviation: distance to the recorded position of "
        "the same human at the same instant, over every human and instant after the start).\n\n"
        + table + "\n")
    print(table)


if __name__ == "__main__":
    main()
