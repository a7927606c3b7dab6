"""`make bench`: every benchmark, each measured against a reference taken in the same run, then one
side-by-side summary (benchmarks/results/summary.json, and printed).

Order: the environment first (benchmarks/bench_env.py, the env's own benchmark, when present; an
inline fallback otherwise), then the learners (bench_updates.py: DSRL against SB3 SAC of the same
width, every method's update throughput, 1 vs 2 threads, the allocator, bf16, the device rows),
the DDIM-5 latencies (bench_diffusion.py, batch 1 and 256), then every other bench_*.py (among them
bench_seed_batch.py: seed-batched gradient steps against the same seeds one by one). Each writes
its own JSON to benchmarks/results/; the summary repeats the headline ratios of the learners' JSONs
next to each other. The machine is shared and noisy: read the ratios, which are measured within one
run against a reference of that run; absolute numbers vary with the load (each JSON records it).

    python benchmarks/run_all.py [--quick]     # --quick: fewer repeats everywhere it is offered
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
#: the learners' benchmarks, run first and in this order (each: extra arguments for --quick)
FIRST = {"bench_updates.py": ["--repeats", "3", "--updates", "4"],
         "bench_diffusion.py": ["--repeats", "3", "--calls", "50"]}
#: the environment's benchmark (owned with the env): run through its own command line if present
ENV_BENCH = HERE / "bench_env.py"
#: benchmarks that are not standalone measurements (helpers, device checks); the before/after
#: comparison needs the git history (a source checkout)
SKIP = {"run_all.py"} | (set() if (HERE.parent / ".git").exists() else {"bench_before_after.py"})


def bench_env_fallback() -> None:
    """Env steps/s through socnav_mj.bench when benchmarks/bench_env.py is not there."""
    from socnav_mj.bench import bench_env as run

    rows = []
    for task, robot in (("Circle15", "holonomic"), ("Square30", "holonomic"), ("Corridor5", "holonomic"),
                        ("Circle15", "mecanum")):
        result = run(task, robot, steps=5000 if robot == "holonomic" else 600)
        print(json.dumps(result), flush=True)
        rows.append(result)
    out = {"load_average": os.getloadavg(), "rows": rows,
           "note": "socnav_mj.bench.bench_env (benchmarks/bench_env.py was not present)"}
    (RESULTS / "env.json").write_text(json.dumps(out, indent=1))


def run_script(script: Path, quick: bool) -> int:
    print(f"== {script.name}", flush=True)
    extra = FIRST.get(script.name, []) if quick else []
    if quick and script == ENV_BENCH:
        extra = ["--quick"]
    return subprocess.call([sys.executable, str(script), *extra])


def _load(name: str) -> dict[str, Any] | None:
    path = RESULTS / name
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def summary() -> dict[str, Any]:
    """The learners' headline numbers side by side, from the JSONs this run wrote."""
    out: dict[str, Any] = {"load_average_at_end": os.getloadavg()}
    upd = _load("updates.json")
    if upd is not None:
        cpu1 = upd["updates_per_s_cpu_median"]["1thread"]
        out["devices"] = upd["setup"]["devices"]
        out["updates_per_s_cpu_1thread"] = cpu1
        out["learners_vs_sb3_sac_same_width_cpu"] = upd["ratio_vs_sb3_sac_same_phase"]["1thread"]["cpu"]
        out["dppo_env_samples_per_s_of_update_cpu"] = upd.get("dppo_env_samples_per_s_of_update_cpu")
        out["speedups"] = upd["speedups"]
        if "cuda" in upd["updates_per_s_wall_median"]:
            out["updates_per_s_wall_cuda"] = upd["updates_per_s_wall_median"]["cuda"]
    before = _load("before_after.json")
    if before is not None:
        out["before_after"] = {"rev": before["setup"]["rev"]} | {
            k: {"speedup_vs_rev": v["speedup_vs_rev"], "update_speed_vs_sb3_sac": v["update_speed_vs_sb3_sac"]}
            for k, v in before.items() if k.startswith("slots_")}
    diff = _load("diffusion.json")
    if diff is not None:
        out["ddim5"] = {k: diff[k] for k in diff if k != "setup" and not isinstance(diff[k], dict)}
    seeds = _load("seed_batch.json")
    if seeds is not None:  # seed-batched DSRL steps vs the same seeds one by one (cpu: CPU time)
        out["seed_batch_ratio_vs_sequential"] = {
            dev: {m: {n: {clock: r["ratio_batched_vs_sequential"] for clock, r in row.items()}
                      for n, row in rows.items()} for m, rows in methods.items()}
            for dev, methods in seeds.items() if dev != "setup"}
    env = _load("env.json")
    if env is not None:
        out["env"] = {k: v for k, v in env.items() if k not in ("rows",)} | {
            "rows": len(env.get("rows", []))}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run of make bench)")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    RESULTS.mkdir(parents=True, exist_ok=True)
    status = 0
    # ---- the environment: its own benchmark when it exists, else the inline fallback
    if ENV_BENCH.is_file():
        status |= run_script(ENV_BENCH, args.quick)
    else:
        bench_env_fallback()
    # ---- the learners, then everything else
    scripts = [HERE / name for name in FIRST if (HERE / name).is_file()]
    scripts += [p for p in sorted(HERE.glob("bench_*.py"))
                if p.name not in FIRST and p.name not in SKIP and p != ENV_BENCH]
    for script in scripts:
        status |= run_script(script, args.quick)
    result = summary()
    (RESULTS / "summary.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return status


if __name__ == "__main__":
    sys.exit(main())
