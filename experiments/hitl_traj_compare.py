"""Fig. real_traj_compare: per HITL task, one episode of the final window, the base and DSRL side by side.

    python experiments/hitl_traj_compare.py runs/hitl_experiment results/hitl/real_compare

For each `ROOT/dsrl/<task>/seed_0` with recorded trajectories (`hitl adapt` keeps the last 100
episodes' of both the adapted policy and its paired base, `--traj-window`), the episode is picked
by `socnav_mj.eval.plots.select_episodes`: the first of the final 100 in which the base broke the
task's convention (the paper: "conventions that were ignored by the base policy prior to
learning"), else the first of them. Its two trajectory files are copied to
`OUT/traj_compare/<task>/traj/` (a few KB; the figure can be redrawn from them; a task whose run
folder is gone keeps the pair copied before) and drawn in the task frame of the HITL run: the scaled
route (goal at 4 m x `[area] scale`), the allowed floor (`[area] width` x `length`, dashed), the
pedestrians' paths. Writes `OUT/real_traj_compare.png`.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.crowd.scenarios import CorridorFlow  # noqa: E402
from socnav_mj.eval.plots import plot_trajectories, select_episodes  # noqa: E402

WINDOW = 100  # the paper's "final 100 episodes"
SIM_GOAL_Y = 4.0  # the simulated corridor's goal (0, +4) before scaling


def _area(seed_dir: Path | None) -> dict:
    """The run's [area] settings, as `hitl adapt` recorded them (else the shipped ones)."""
    record = seed_dir / "hitl.json" if seed_dir else None
    if record and record.is_file():
        return json.loads(record.read_text())["settings"]["area"]
    from socnav_mj.hitl.settings import load_settings

    a = load_settings().area
    return {"width": a.width, "length": a.length, "scale": a.scale}


def _pairs(out: Path) -> list[tuple[str, Path, list[int]]]:
    """Every task's pair under `OUT/traj_compare` (the record): fresh copies and earlier ones alike."""
    rows = []
    for traj in sorted(out.glob("traj_compare/*/traj")):
        adapted = sorted(traj.glob("adapted_*.npz"))
        if len(adapted) != 1:
            continue
        episode = int(adapted[0].stem.split("_")[1])
        if (traj / f"base_{episode:05d}.npz").is_file():
            rows.append((traj.parent.name, traj.parent, [episode]))
    return rows


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    root, out = Path(argv[0]), Path(argv[1])
    area = None
    for seed_dir in sorted(root.glob("dsrl/*/seed_0")):
        task = seed_dir.parent.name
        episodes = select_episodes(seed_dir, k=1, window=WINDOW)
        if not episodes:
            print(f"hitl_traj_compare: {task}: no recorded trajectories yet")
            continue
        dst = out / "traj_compare" / task / "traj"
        dst.mkdir(parents=True, exist_ok=True)
        for stale in dst.glob("*.npz"):  # one pair per task
            stale.unlink()
        for kind in ("base", "adapted"):
            shutil.copy2(seed_dir / "traj" / f"{kind}_{episodes[0]:05d}.npz", dst)
        area = area or _area(seed_dir)
    rows = _pairs(out)
    if not rows:
        print(f"hitl_traj_compare: no DSRL run under {root} has recorded trajectories", file=sys.stderr)
        return 1
    area = area or _area(None)  # only earlier pairs: the shipped area
    w, length, scale = float(area["width"]), float(area["length"]), float(area["scale"])
    # the corridor's pedestrians turn round beyond the floor's ends, at its scaled half length
    half_y = max(length / 2, CorridorFlow.half_length * scale) + 0.3
    path = plot_trajectories(rows, out / "real_traj_compare.png", method="DSRL",
                             goal=(0.0, SIM_GOAL_Y * scale),
                             extent=((-w / 2 - 0.4, w / 2 + 0.4), (-half_y, half_y)), floor=(w, length))
    chosen = ", ".join(f"{task} episode {episodes[0]}" for task, _, episodes in rows)
    print(f"hitl_traj_compare: {path} ({chosen})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
