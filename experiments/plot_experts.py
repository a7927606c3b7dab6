"""Learning curves and test-seed results of the SAC / QSM experts (experiments/pretrain_experts.sh).

    python experiments/plot_experts.py                      # curves + test evaluation + tables
    python experiments/plot_experts.py --root runs/experts_v3 runs/experts_sac_alpha001 --stopped-final  # two waves
    python experiments/plot_experts.py --eval-run DIR       # only evaluate one run's expert
    python experiments/plot_experts.py --stopped-final      # also accept runs stopped (SIGTERM) before their planned steps

Reads every runs/experts/<algo>_s<seed>/{progress,eval}.csv and writes
- results/experts/learning_curves.png: validation success / return (deterministic, 50 val seeds)
  and training success / return (binned per 1000 env steps) vs env steps, mean +- std over seeds,
  one colour per algorithm;
- results/experts/summary.json and summary.md: each final expert on the 500 test seeds (Square30,
  holonomic, deterministic actions), per run and mean +- std per algorithm;
- assets/policies/experts/<algo>_s<seed>.pt: copies of the final expert.pt files (checked small);
- results/experts/runs/<run>/: each run's config.json, progress.csv, eval.csv, test_eval.json.
The test evaluation of a run is cached in <run>/test_eval.json (recomputed when expert.pt is newer).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
COLORS = {"qsm": "tab:blue", "sac": "tab:orange"}
METRICS = ("success_rate", "collision_rate", "timeout_rate", "nav_time", "return")
MAX_EXPERT_BYTES = 1_000_000  # actor weights + config only; anything larger holds something else
BIN = 1000  # env steps per bin of the training curves


def read_csv(path: Path) -> list[dict[str, float]]:
    if not path.exists():
        return []
    with open(path) as f:
        return [{k: (float(v) if v not in ("", None) else math.nan) for k, v in r.items()}
                for r in csv.DictReader(f)]  # fmt: skip


def find_runs(root: Path) -> dict[str, Path]:
    """{'qsm_s0': path, ...} for every run dir with a config.json."""
    return {p.name: p for p in sorted(root.glob("*_s*")) if (p / "config.json").is_file()}


def eval_run(run: Path, force: bool = False) -> dict[str, Any]:
    """The run's final expert on the 500 test seeds, cached in <run>/test_eval.json."""
    import torch

    from socnav_mj.eval import evaluate, suite_seeds
    from socnav_mj.pipeline.pretrain import load_expert, make_env

    torch.set_num_threads(1)
    cache, expert_path = run / "test_eval.json", run / "expert.pt"
    if (not force and cache.exists()
            and cache.stat().st_mtime >= expert_path.stat().st_mtime):  # fmt: skip
        return json.loads(cache.read_text())
    policy = load_expert(expert_path)
    task, robot = policy.meta["task"], policy.meta["robot"]
    seeds = suite_seeds("test")
    t0 = time.perf_counter()
    summary, _ = evaluate(lambda: make_env(task, robot), policy, seeds, progress=False)
    out = {
        "run": run.name, "algo": policy.algo, "seed": policy.meta["seed"], "task": task,
        "robot": robot, "suite": "test", "seeds": [seeds[0], seeds[-1]],
        "deterministic": True, "expert_env_steps": policy.meta["env_steps"],
        "expert_updates": policy.meta["updates"], "eval_wall_s": time.perf_counter() - t0,
        **summary,
    }  # fmt: skip
    tmp = cache.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(out, indent=2) + "\n")
    os.replace(tmp, cache)
    return out


def binned(rows: list[dict[str, float]], key: str, edges: np.ndarray) -> np.ndarray:
    """Mean of `key` over the episodes ending in each env-step bin (nan where none)."""
    steps = np.array([r["env_steps"] for r in rows])
    vals = np.array([r[key] for r in rows])
    idx = np.digitize(steps, edges[1:-1])
    return np.array([np.nanmean(vals[idx == i]) if np.any(idx == i) else np.nan
                     for i in range(len(edges) - 1)])  # fmt: skip


def plot(runs: dict[str, Path], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(15, 7.5), sharex=True)
    panels = [("val", "success_rate", "validation success rate (50 val seeds)"),
              ("val", "collision_rate", "validation collision rate"),
              ("val", "return", "validation return"),
              ("train", "success", f"training success rate (per {BIN} steps)"),
              ("train", "collision", f"training collision rate (per {BIN} steps)"),
              ("train", "ep_return", f"training episode return (per {BIN} steps)")]  # fmt: skip
    by_algo: dict[str, list[Path]] = {}
    for name, p in runs.items():
        by_algo.setdefault(name.split("_s")[0], []).append(p)
    max_steps = max((read_csv(p / "progress.csv") or [{"env_steps": 0}])[-1]["env_steps"]
                    for p in runs.values())  # fmt: skip
    edges = np.arange(0, max(max_steps, BIN) + BIN, BIN)
    for ax, (kind, key, title) in zip(axes.flat, panels, strict=True):
        for algo, paths in sorted(by_algo.items()):
            curves, xs = [], None
            for p in paths:
                if kind == "val":
                    rows = read_csv(p / "eval.csv")
                    if not rows:
                        continue
                    x = np.array([r["env_steps"] for r in rows])
                    y = np.array([r[key] for r in rows])
                    ax.plot(x, y, color=COLORS.get(algo), alpha=0.25, lw=0.8)
                    curves.append((x, y))
                else:
                    rows = read_csv(p / "progress.csv")
                    if not rows:
                        continue
                    curves.append((edges[1:], binned(rows, key, edges)))
            if not curves:
                continue
            # common x: the steps every seed has reached (runs may be at different points)
            n = min(len(c[0]) for c in curves)
            xs = curves[0][0][:n]
            ys = np.array([c[1][:n] for c in curves])
            mean, std = np.nanmean(ys, 0), np.nanstd(ys, 0)
            ax.plot(xs, mean, color=COLORS.get(algo), lw=2,
                    label=f"{algo.upper()} (n={len(curves)} seeds)")  # fmt: skip
            ax.fill_between(xs, mean - std, mean + std, color=COLORS.get(algo), alpha=0.2)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        if "success" in key or "collision" in key:
            ax.set_ylim(-0.02, 1.02)
        starts = {json.loads((p / "config.json").read_text())["hparams"]["learning_starts"]
                  for p in runs.values()}  # fmt: skip
        for ls in starts:
            ax.axvline(ls, color="grey", ls=":", lw=1)
    for ax in axes[1]:
        ax.set_xlabel("env steps")
    axes[0, 0].legend(loc="upper left", title="dotted: learning_starts", title_fontsize=8)
    fig.suptitle("Square30 (30 ORCA pedestrians), holonomic robot: experts, mean ± std over seeds")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def mean_std(vals: list[float | None]) -> dict[str, float | None]:
    v = [x for x in vals if x is not None]
    if not v:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(np.mean(v)), "std": float(np.std(v)), "n": len(v)}


def summarize(evals: dict[str, dict[str, Any]]) -> dict[str, Any]:
    algos: dict[str, dict[str, Any]] = {}
    for name, ev in sorted(evals.items()):
        algos.setdefault(ev["algo"], {"runs": []})["runs"].append(name)
    for d in algos.values():
        for m in METRICS:
            d[m] = mean_std([evals[r][m] for r in d["runs"]])
    return {"suite": "test (seeds 1000..1499)", "task": "Square30", "robot": "holonomic",
            "deterministic": True, "runs": evals, "per_algo": algos}  # fmt: skip


def fmt(x: float | None, pct: bool) -> str:
    if x is None:
        return "-"
    return f"{100 * x:.1f}" if pct else f"{x:.2f}"


def markdown(summary: dict[str, Any]) -> str:
    head = ("| run | env steps | updates | success % | collision % | timeout % | nav time (s) "
            "| return |\n|---|---:|---:|---:|---:|---:|---:|---:|\n")  # fmt: skip
    lines = []
    for name, ev in summary["runs"].items():
        lines.append(f"| {name} | {ev['expert_env_steps']} | {ev['expert_updates']} | "
                     f"{fmt(ev['success_rate'], True)} | {fmt(ev['collision_rate'], True)} | "
                     f"{fmt(ev['timeout_rate'], True)} | {fmt(ev['nav_time'], False)} | "
                     f"{fmt(ev['return'], False)} |")  # fmt: skip
    for algo, d in summary["per_algo"].items():
        cells = []
        for m in METRICS:
            pct = m.endswith("_rate")
            ms = d[m]
            cells.append("-" if ms["mean"] is None else
                         f"{fmt(ms['mean'], pct)} ± {fmt(ms['std'], pct)}")  # fmt: skip
        lines.append(f"| **{algo.upper()}** (mean ± std, n={len(d['runs'])}) | | | "
                     + " | ".join(cells) + " |")  # fmt: skip
    todo = "".join(f"- {name}: still training, {d['expert_env_steps']}/{d['planned_env_steps']} "
                   "env steps at its last checkpoint (not evaluated)\n"
                   for name, d in summary.get("in_progress", {}).items())  # fmt: skip
    return ("# Square30 experts on the 500 test seeds (holonomic, deterministic actions)\n\n"
            "Navigation time is over successful episodes only (CrowdNav).\n\n"
            + head + "\n".join(lines) + "\n" + (f"\n{todo}" if todo else ""))  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, nargs="+", default=[REPO / "runs" / "experts"],
                    help="one or more run roots (e.g. QSM and SAC waves run into different roots)")
    ap.add_argument("--results", type=Path, default=REPO / "results" / "experts")
    ap.add_argument("--assets", type=Path, default=REPO / "assets" / "policies" / "experts")
    ap.add_argument("--eval-run", type=Path, default=None, help="only evaluate this run dir")
    ap.add_argument("--no-eval", action="store_true", help="curves only")
    ap.add_argument("--stopped-final", action="store_true",
                    help="treat runs stopped before their planned steps as final (their last checkpoint's expert)")
    ap.add_argument("--force", action="store_true", help="re-run cached test evaluations")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if args.eval_run is not None:
        print(json.dumps(eval_run(args.eval_run, force=args.force)))
        return 0
    runs: dict[str, Path] = {}
    for root in args.root:
        for name, p in find_runs(root).items():
            if name in runs:
                print(f"run {name} is in two roots: {runs[name]} and {p}", file=sys.stderr)
                return 2
            runs[name] = p
    if not runs:
        print(f"no runs under {' '.join(map(str, args.root))}", file=sys.stderr)
        return 1
    plot(runs, args.results / "learning_curves.png")
    print(f"wrote {args.results / 'learning_curves.png'} ({len(runs)} runs)")
    if args.no_eval:
        return 0
    import torch

    evals, in_progress = {}, {}
    for name, p in runs.items():
        if not re.fullmatch(r"(sac|qsm)_s\d+", name) or not (p / "expert.pt").exists():
            continue
        planned = json.loads((p / "config.json").read_text())["steps"]
        at = int(torch.load(p / "expert.pt", weights_only=True)["env_steps"])
        if at < planned and not args.stopped_final:  # an intermediate expert: neither evaluated on test nor published
            in_progress[name] = {"expert_env_steps": at, "planned_env_steps": planned}
            print(f"{name}: still training ({at}/{planned} env steps at its last checkpoint)")
            continue
        evals[name] = eval_run(p, force=args.force)
        size = (p / "expert.pt").stat().st_size
        if size > MAX_EXPERT_BYTES:
            raise SystemExit(f"{p / 'expert.pt'} is {size} bytes: not an actor-only file")
        args.assets.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(p / "expert.pt", args.assets / f"{name}.pt")
    for name, p in runs.items():  # the logged results travel with the repo (runs/ is gitignored)
        dst = args.results / "runs" / name
        dst.mkdir(parents=True, exist_ok=True)
        for f in ("config.json", "progress.csv", "eval.csv", "test_eval.json"):
            if (p / f).exists():
                shutil.copyfile(p / f, dst / f)
    summary = summarize(evals)
    summary["in_progress"] = in_progress
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (args.results / "summary.md").write_text(markdown(summary))
    print(markdown(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
