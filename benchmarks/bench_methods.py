"""Cost of every registered adaptation method in a real adaptation run, against DSRL's in the same run.

For each adaptation method of socnav_mj.algos.registry (whatever is registered when this runs), one
short `socnav_mj.pipeline.adapt.adapt_seed` run (mecanum Corridor5KeepRight, seed 0, one torch thread,
the real loop: warm-up, acting, updates, paired base episodes) measures
- update throughput: gradient steps per second of update time for a replay method; for a rollouts
  method (PPO-style) env samples per second of update time (each collected transition counted once),
  and sample passes per second (x its `update_epochs`, where it has one);
- wall time per 100 episodes, extrapolated: learning-phase wall time per env step of the run x the
  paired base's mean episode length (the same length for every method, so the ratio compares cost per
  step, not how long each method's few episodes happened to be) x 100; the run's own mean episode
  length and its measured seconds per learning-phase episode are recorded too. A rollouts method
  runs two whole update cycles (2 x its `episodes_per_update`) and is timed over them.
DSRL runs first and last (the machine is shared: its two runs bracket the others, their mean is the
reference of the ratios). The loop's timers read process CPU time here (`time.perf_counter` points at
`time.process_time` during the runs), so other jobs on the machine do not count against a method. A method whose run fails is recorded with the error, the others go on.
Base: the shipped base if present, else a random-weight base of the shipped architecture (then
episodes are assumed 40 steps long; see bench_dsrl.py).

    python benchmarks/bench_methods.py [--episodes 12] [--learning-starts 150] [--methods dsrl ...]
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import platform
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_dsrl import pick_base  # noqa: E402

from socnav_mj.algos.registry import get_method, method_names  # noqa: E402
from socnav_mj.pipeline.adapt import AdaptSettings, adapt_seed  # noqa: E402

TASK, ROBOT, REFERENCE = "Corridor5KeepRight", "mecanum", "dsrl"


def _fields(method: str) -> set[str]:
    return {f.name for f in dataclasses.fields(get_method(method, "adaptation").config_cls())}


def measure(method: str, base: Any, episodes: int, learning_starts: int) -> dict[str, Any]:
    """One short adaptation run of `method`; its timers and logs -> throughput and per-step cost."""
    fields = _fields(method)
    learns_from = get_method(method, "adaptation").learns_from
    overrides = {"learning_starts": learning_starts} if "learning_starts" in fields else {}
    settings = AdaptSettings(task=TASK, robot=ROBOT, method=method, episodes=episodes, traj_window=0,
                             overrides=overrides, checkpoint_minutes=1e9)
    cfg = settings.method_config()
    per_update = getattr(cfg, "episodes_per_update", None)
    if learns_from == "rollouts" and per_update:  # two whole cycles, whatever --episodes says
        settings.episodes = 2 * int(per_update)
    wall_clock = time.perf_counter
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "seed_0"
        t0 = wall_clock()
        time.perf_counter = time.process_time  # the loop's timers: CPU seconds of this process
        try:
            summary = adapt_seed(settings, 0, run_dir, progress=False, base=base)
        finally:
            time.perf_counter = wall_clock
        wall = wall_clock() - t0
        with open(run_dir / "episodes.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        with open(run_dir / "base_episodes.csv", newline="") as f:
            base_rows = list(csv.DictReader(f))
    wall_inc = np.diff([0.0, *[float(r["wall_s"]) for r in rows]])
    # learning phase. Replay: the episodes after the first one with an update (updates start once
    # max(learning_starts, batch_size) transitions are stored, then run every step). Rollouts: whole
    # collect-then-update cycles, from the first episode to the last one that ended in an update (an
    # episode between updates costs no update time, so a window cut mid-cycle would flatter it)
    cum = [int(r["updates"]) for r in rows]
    updated = [i for i, c in enumerate(cum) if c > (cum[i - 1] if i else 0)]
    if learns_from == "replay":
        learn = list(range(updated[0] + 1, len(rows))) if updated else []
    else:
        learn = list(range(updated[-1] + 1)) if updated else []
    steps_learn = sum(int(rows[i]["steps"]) for i in learn)
    t_learn = float(sum(wall_inc[i] for i in learn))
    out: dict[str, Any] = {
        "learns_from": learns_from, "overrides": overrides, "wall_s": round(wall, 2),
        "episodes_per_update": per_update,
        "episodes": len(rows), "learning_episodes": len(learn), "env_steps": summary["total_steps"],
        "updates": summary["updates"], "update_s": summary["update_s"],
        "mean_episode_steps": round(float(np.mean([int(r["steps"]) for r in rows])), 1),
        "base_episode_steps_mean": round(float(np.mean([int(r["steps"]) for r in base_rows])), 1),
    }
    if not learn or summary["update_s"] <= 0:
        return out | {"status": "no learning phase measured: raise --episodes or lower "
                                "--learning-starts"}
    if learns_from == "replay":
        out["update_throughput"] = {"unit": "gradient steps/s",
                                    "value": round(summary["updates"] / summary["update_s"], 2)}
    else:
        epochs = getattr(cfg, "update_epochs", None)
        samples = steps_learn / summary["update_s"]
        out["update_throughput"] = {"unit": "env samples/s of update time", "value": round(samples, 1)}
        if epochs is not None:
            out["sample_passes_per_s"] = round(samples * int(epochs), 1)
    out["learning_phase_ms_per_env_step"] = round(1e3 * t_learn / max(steps_learn, 1), 2)
    out["measured_s_per_learning_episode"] = round(t_learn / len(learn), 3)
    if len(learn) < 5:
        out["caution"] = f"only {len(learn)} learning-phase episodes measured"
    return out | {"status": "ok"}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=12)
    p.add_argument("--learning-starts", type=int, default=150)
    p.add_argument("--methods", nargs="+", default=None,
                   help="adaptation methods (default: every registered one)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "methods.json"))
    a = p.parse_args()
    torch.set_num_threads(1)
    methods = a.methods or method_names("adaptation")
    if REFERENCE not in method_names("adaptation"):
        raise SystemExit(f"{REFERENCE} is not registered: nothing to compare against")
    base, base_kind, shipped = pick_base()
    order = [REFERENCE] + [m for m in methods if m != REFERENCE] + [REFERENCE]
    runs: dict[str, list[dict[str, Any]]] = {}
    for m in order:
        print(f"measuring {m} ...", file=sys.stderr)
        try:
            r = measure(m, base, a.episodes, a.learning_starts)
        except Exception as e:  # noqa: BLE001 - one broken method must not hide the others' numbers
            here = f"{ROOT}{os.sep}"  # the results name files relative to the repository
            r = {"status": f"failed: {type(e).__name__}: {e}".replace(here, ""),
                 "traceback": traceback.format_exc(limit=3).replace(here, "")}
        runs.setdefault(m, []).append(r)
    # the shipped base's own episode length; a random-weight base's episodes say nothing about it
    ok_ref = [r for r in runs[REFERENCE] if r.get("status") == "ok"]
    ep_len = float(np.mean([r["base_episode_steps_mean"] for r in ok_ref])) if shipped and ok_ref \
        else 40.0
    results: dict[str, Any] = {}
    for m, rs in runs.items():
        ok = [r for r in rs if r.get("status") == "ok"]
        entry: dict[str, Any] = {"runs": rs}
        if ok:
            entry["update_throughput"] = {
                "unit": ok[0]["update_throughput"]["unit"],
                "value": round(float(np.mean([r["update_throughput"]["value"] for r in ok])), 2)}
            ms = float(np.mean([r["learning_phase_ms_per_env_step"] for r in ok]))
            entry["wall_s_per_100_episodes"] = round(100 * ep_len * ms / 1e3, 1)
        results[m] = entry
    ref = results[REFERENCE]
    for entry in results.values():
        if "wall_s_per_100_episodes" not in entry or "wall_s_per_100_episodes" not in ref:
            continue
        same_unit = entry["update_throughput"]["unit"] == ref["update_throughput"]["unit"]
        entry["vs_dsrl"] = {
            "wall_time_ratio": round(entry["wall_s_per_100_episodes"] / ref["wall_s_per_100_episodes"], 3),
            "update_throughput_ratio": round(entry["update_throughput"]["value"]
                                             / ref["update_throughput"]["value"], 3) if same_unit
            else None,  # gradient steps vs PPO samples: no common unit
        }
    out = {
        "setup": {
            "task": TASK, "robot": ROBOT, "base": base_kind, "episodes": a.episodes,
            "learning_starts": a.learning_starts, "torch_threads": 1, "timers": "process CPU time",
            "torch": torch.__version__,
            "python": platform.python_version(), "cpu_count": os.cpu_count(),
            "load_average_1min": os.getloadavg()[0], "episode_steps_for_extrapolation": ep_len,
            "order": order,
            "note": "shared machine; paired base episodes included in every wall time; each method "
                    "at its baselines/<method>.toml config (learning_starts lowered where it has one)",
        },
        "methods": results,
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({m: {k: v for k, v in e.items() if k != "runs"} for m, e in results.items()},
                     indent=2))


if __name__ == "__main__":
    main()
