"""`socnav-mj compare`: every adaptation method on every task and seed, then the paper's comparison.

    socnav-mj compare --methods dsrl residual policy_decorator dppo \\
        --tasks Circle15 Corridor5Area Corridor5KeepLeft Corridor5KeepRight --seeds 0 1 2 \\
        --episodes 5000 --out runs/compare [--window 100] [--robot mecanum] [--base PATH] [--jobs J] \\
        [--analyse-only] [--set method.key=value ...]

Why it looks like this:
- One run is one `socnav-mj adapt --seeds s` process into `<out>/<method>/<task>/seed_<s>/` (its log in
  `seed_<s>.log` next to it). A separate process per run keeps a crash, an out-of-memory kill or a
  stuck run local: the others go on, the failure is reported and the command exits non-zero at the end.
  Seeds of one method x task share an adapt `--out`, which adapt allows (it locks each seed folder).
- Every name (methods, tasks, robot, `--set` keys) is checked before the first process starts, so a
  typo costs nothing and leaves `--out` untouched.
- A rerun continues the grid: a finished run is skipped, a run with a checkpoint gets `--resume`
  (adapt continues it exactly), a run with data but no checkpoint is reported and left as it is (a
  fresh start would be refused by adapt, and deleting it is the user's call), a missing one starts.
  "Finished": at least `--episodes` rows in episodes.csv and a checkpoint written after the last row.
- The comparison itself is socnav_mj.eval.protocol's (paired differences from the unsteered base, window
  means, mean +- std over seeds), on finished runs only: Fig. per_eval_sim, `summary.{md,json}` and
  `orderings.{md,json}`, a check of the orderings the paper reads off that figure (Sec. V-C 1). Each
  ordering is reported as held, did not hold, or not measurable (a method or the seed spread missing).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from socnav_mj.algos.hparams import parse_set
from socnav_mj.argtypes import Distinct, nonneg_int, positive_int
from socnav_mj.pipeline.common import atomic_write_json

#: the paper's comparison methods by their registry names (Sec. V-A)
DSRL, RESIDUAL, DECORATOR, DPPO = "dsrl", "residual", "policy_decorator", "dppo"
#: methods that the paper reports dipping below the base's success during training
DIPPING = (RESIDUAL, DPPO)
MAX_DROP = 0.05  # (a) and (b): 5 points of success rate
HELD, NOT_HELD, NOT_MEASURABLE = "held", "did not hold", "not measurable"


class CompareError(ValueError):
    """A bad request (name, override, empty folder): reported before anything runs."""


# ---------------------------------------------------------------------------------------------------------
# the grid
# ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Run:
    """One (method, task, seed) of the grid and where it lives."""

    method: str
    task: str
    seed: int
    out: Path  # the compare --out

    @property
    def task_dir(self) -> Path:
        return self.out / self.method / self.task

    @property
    def seed_dir(self) -> Path:
        return self.task_dir / f"seed_{self.seed}"

    @property
    def log_path(self) -> Path:
        return self.task_dir / f"seed_{self.seed}.log"

    @property
    def label(self) -> str:
        return f"{self.method}/{self.task}/seed_{self.seed}"


def episode_rows(seed_dir: Path) -> int:
    """Data rows of `seed_dir/episodes.csv` (0 when missing); cheap enough to poll while runs train."""
    try:
        with open(seed_dir / "episodes.csv", "rb") as f:
            return max(sum(1 for _ in f) - 1, 0)
    except FileNotFoundError:
        return 0


def recorded_episodes(seed_dir: Path) -> int | None:
    """The episode target a run recorded in its config.json (None when unreadable)."""
    try:
        return int(json.loads((seed_dir / "config.json").read_text())["settings"]["episodes"])
    except (OSError, KeyError, ValueError, TypeError):
        return None


def run_state(seed_dir: Path, episodes: int | None) -> str:
    """`finished`, `resume` (a checkpoint to continue), `orphan` (data, no checkpoint) or `missing`.

    Finished needs the checkpoint to be newer than the last logged row: rows written after the last
    checkpoint are truncated by a resume, so such a run is continued, not counted.
    """
    ckpt, log = seed_dir / "checkpoint.pt", seed_dir / "episodes.csv"
    target = episodes if episodes is not None else recorded_episodes(seed_dir)
    if ckpt.is_file():
        done = (target is not None and log.is_file() and episode_rows(seed_dir) >= target
                and ckpt.stat().st_mtime_ns >= log.stat().st_mtime_ns)
        return "finished" if done else "resume"
    if seed_dir.is_dir() and any((seed_dir / n).exists()
                                 for n in ("config.json", "episodes.csv", "base_episodes.csv")):
        return "orphan"
    return "missing"


def parse_method_sets(items: Sequence[str], methods: Sequence[str]) -> dict[str, dict[str, Any]]:
    """`method.key=value` strings -> {method: {key: value}}; the method must be one of `methods`."""
    out: dict[str, dict[str, Any]] = {m: {} for m in methods}
    for item in items:
        lhs, sep, _ = item.partition("=")
        method, dot, _key = lhs.partition(".")
        if not sep or not dot or not _key.strip():
            raise CompareError(f"--set {item!r}: expected METHOD.KEY=VALUE, e.g. dsrl.noise_bound=3.0")
        method = method.strip()
        if method not in out:
            raise CompareError(f"--set {item!r}: method {method!r} is not in --methods {list(methods)}")
        key, value = parse_set(item.split(".", 1)[1])
        out[method][key] = value
    return out


@dataclass
class Grid:
    """The validated request: what to run and how each run's adapt command looks."""

    methods: list[str]
    tasks: list[str]
    seeds: list[int]
    out: Path
    episodes: int | None
    window: int = 100
    robot: str = "mecanum"
    base: str | None = None
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    raw_sets: dict[str, list[str]] = field(default_factory=dict)  # method -> its `key=value` strings

    def runs(self) -> list[Run]:
        # seeds outermost: a grid cut short still has every method x task at the same seeds
        return [Run(m, t, s, self.out) for s in self.seeds for t in self.tasks for m in self.methods]

    def command(self, run: Run, resume: bool) -> list[str]:
        """The `socnav-mj adapt` process of one run (one seed, this grid's settings)."""
        assert self.episodes is not None
        cmd = [sys.executable, "-m", "socnav_mj.pipeline.adapt", "--task", run.task,
               "--method", run.method, "--robot", self.robot, "--episodes", str(self.episodes),
               "--seeds", str(run.seed), "--out", str(run.task_dir), "--window", str(self.window),
               "--traj-window", str(min(self.window, self.episodes)), "--no-progress", "--json"]
        cmd += ["--base", self.base] if self.base is not None else []
        cmd += [x for kv in self.raw_sets.get(run.method, []) for x in ("--set", kv)]
        return cmd + ["--resume"] * resume


def validate(methods: Sequence[str], tasks: Sequence[str], robot: str, base: str | None,
             sets: Sequence[str], check_configs: bool = True) -> dict[str, dict[str, Any]]:
    """Check every name before anything runs; returns the per-method overrides.

    Methods: the registry's adaptation methods; tasks: the task folders' names (exact spelling: they
    name the run folders); robot: by building each task's env once; `--set`: through each method's
    own config check (what adapt does first), so a bad key fails here, not in worker 7 of 12.
    """
    from socnav_mj.algos.registry import method_names
    from socnav_mj.suite.config import task_files

    known_m = method_names("adaptation")
    bad_m = [m for m in methods if m not in known_m]
    if bad_m:
        raise CompareError(f"unknown method(s) {bad_m}; registered adaptation methods: {known_m}")
    from socnav_mj.tasknames import canonical_task

    known_t = sorted(task_files())

    def known(task: str) -> bool:
        try:
            return canonical_task(task) == task  # the recorded (versioned) name names the folder
        except ValueError:
            return False

    bad_t = [t for t in tasks if not known(t)]
    if bad_t:
        raise CompareError(f"unknown task(s) {bad_t}; known tasks: {known_t}")
    overrides = parse_method_sets(sets, methods)
    if not check_configs:
        return overrides
    from socnav_mj.pipeline.adapt import AdaptSettings, _make_env

    for m in methods:
        try:
            AdaptSettings(task=tasks[0], method=m, robot=robot, overrides=overrides[m]).method_config()
        except ValueError as e:
            raise CompareError(f"method {m}: {e}") from e
    for t in tasks:
        _make_env(AdaptSettings(task=t, robot=robot)).close()
    if base is not None and not Path(base).is_file():
        raise CompareError(f"--base {base} does not exist")
    return overrides


# ---------------------------------------------------------------------------------------------------------
# running
# ---------------------------------------------------------------------------------------------------------
def _progress(total_runs: int, total_episodes: int, enabled: bool) -> Any:
    if not enabled:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total_episodes, unit="ep", desc=f"compare 0/{total_runs} runs", file=sys.stderr,
                dynamic_ncols=True)


def run_grid(grid: Grid, jobs: int = 1, progress: bool = True,
             poll_s: float = 0.5) -> dict[str, list[dict[str, Any]]]:
    """Run every missing or unfinished run of `grid`, at most `jobs` processes at a time.

    Returns {"skipped", "orphans", "finished", "failed"}: lists of {"run", ...}. A failed run does not
    stop the others.
    """
    assert grid.episodes is not None
    todo: list[tuple[Run, bool]] = []
    report: dict[str, list[dict[str, Any]]] = {"skipped": [], "orphans": [], "finished": [],
                                               "failed": []}
    for run in grid.runs():
        state = run_state(run.seed_dir, grid.episodes)
        if state == "finished":
            report["skipped"].append({"run": run.label})
        elif state == "orphan":
            report["orphans"].append({
                "run": run.label, "path": str(run.seed_dir),
                "why": "holds data but no checkpoint.pt (killed before its first checkpoint); left "
                       "untouched: delete the folder to start this run again"})
        else:
            todo.append((run, state == "resume"))
    every = [r for r, _ in todo]
    total_eps = grid.episodes * len(every)
    start_rows = {r: min(episode_rows(r.seed_dir), grid.episodes) for r in every}
    pbar = _progress(len(every), total_eps, progress and bool(every))
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    running: dict[Run, tuple[subprocess.Popen, Any, float]] = {}
    shown, done_runs = sum(start_rows.values()), 0
    last_status: tuple[int, int, int] | None = None
    if pbar is not None:
        pbar.update(shown)
    queue = list(todo)
    try:
        while queue or running:
            while queue and len(running) < jobs:
                run, resume = queue.pop(0)
                run.task_dir.mkdir(parents=True, exist_ok=True)
                log = open(run.log_path, "a")  # noqa: SIM115 - closed when the process ends
                log.write(f"$ {' '.join(grid.command(run, resume))}\n")
                log.flush()
                proc = subprocess.Popen(grid.command(run, resume), stdout=log,
                                        stderr=subprocess.STDOUT, env=env)
                running[run] = (proc, log, time.monotonic())
            time.sleep(poll_s)
            for run in [r for r, (p, _, _) in running.items() if p.poll() is not None]:
                proc, log, t0 = running.pop(run)
                log.close()
                entry = {"run": run.label, "rc": proc.returncode,
                         "wall_s": round(time.monotonic() - t0, 1)}
                if proc.returncode == 0 and run_state(run.seed_dir, grid.episodes) == "finished":
                    report["finished"].append(entry)
                else:
                    report["failed"].append(entry | {"log": str(run.log_path),
                                                     "tail": _tail(run.log_path)})
                done_runs += 1
            if pbar is not None:
                now = sum(min(episode_rows(r.seed_dir), grid.episodes) for r in every)
                pbar.update(max(now - shown, 0))
                shown = max(now, shown)
                status = (done_runs, len(running), len(report["failed"]))
                if status != last_status:  # redraw on news only (runs are minutes long)
                    pbar.set_description(f"compare {done_runs}/{len(every)} runs", refresh=False)
                    pbar.set_postfix(running=len(running), failed=len(report["failed"]))
                    last_status = status
    finally:
        for proc, _log, _ in running.values():  # interrupted: stop our workers (they checkpoint)
            proc.terminate()
        for proc, log, _ in running.values():
            proc.wait()
            log.close()
        if pbar is not None:
            pbar.close()
    return report


def _tail(path: Path, n: int = 5) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


# ---------------------------------------------------------------------------------------------------------
# analysis
# ---------------------------------------------------------------------------------------------------------
def finished_seeds(task_dir: Path, seeds: Sequence[int], episodes: int | None) -> list[int]:
    return [s for s in seeds if run_state(task_dir / f"seed_{s}", episodes) == "finished"]


def analyse_grid(out: Path, methods: Sequence[str], tasks: Sequence[str], seeds: Sequence[int],
                 window: int, episodes: int | None) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """analyse_run for every method x task over its finished seeds: ({method: {task: analysis}}, notes)."""
    from socnav_mj.eval.protocol import analyse_run

    analyses: dict[str, dict[str, Any]] = {m: {} for m in methods}
    notes: list[str] = []
    for m in methods:
        for t in tasks:
            task_dir = out / m / t
            done = finished_seeds(task_dir, seeds, episodes)
            missing = [s for s in seeds if s not in done]
            if missing:
                notes.append(f"{m}/{t}: seeds {missing} not finished, left out")
            if not done:
                continue
            try:
                r = analyse_run(task_dir, window=window, task=t, seeds=done)
            except ValueError as e:
                notes.append(f"{m}/{t}: {e}")
                continue
            if "diff" not in r:
                notes.append(f"{m}/{t}: no paired base episodes (run with --no-base-reference?)")
                continue
            r["base_checksums"] = sorted({_checksum(task_dir / f"seed_{s}") for s in done})
            analyses[m][t] = r
    return analyses, notes


def _checksum(seed_dir: Path) -> str:
    try:
        return str(json.loads((seed_dir / "config.json").read_text())["base_checksum"])[:16]
    except (OSError, KeyError, ValueError):
        return "unknown"


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def _episode_range(r: Mapping[str, Any], i: int) -> list[int]:
    end = int(r["episodes"][i])
    return [end - int(r["window"]), end - 1]


def worst_window(r: Mapping[str, Any], metric: str = "success_rate") -> dict[str, Any]:
    """Worst window Δ `metric` (lowest where larger is better, highest for nav time) of the seed mean,
    and of any single seed, with their episode ranges."""
    from socnav_mj.eval.protocol import METRICS

    sign = float(METRICS[metric]["better"])
    n = len(r["episodes"])
    mean = [sign * _num(v) for v in r["diff"][metric]["mean"][:n]]
    finite = [i for i in range(n) if math.isfinite(mean[i])]
    out: dict[str, Any] = {"mean": None, "mean_episodes": None, "seed": None, "seed_value": None,
                           "seed_episodes": None}
    if finite:
        i = min(finite, key=lambda k: mean[k])
        out |= {"mean": sign * mean[i], "mean_episodes": _episode_range(r, i)}
    best: tuple[float, int, int] | None = None
    for seed, d in zip(r["seeds"], r["per_seed_diff"], strict=True):
        for i, v in enumerate(d[metric][:n]):
            v = sign * _num(v)
            if math.isfinite(v) and (best is None or v < best[0]):
                best = (v, seed, i)
    if best is not None:
        out |= {"seed_value": sign * best[0], "seed": best[1],
                "seed_episodes": _episode_range(r, best[2])}
    return out


def summarise(r: Mapping[str, Any]) -> dict[str, Any]:
    """One method x task: final-window Δ (mean, std over seeds), worst window Δ success, spread."""
    n = len(r["episodes"])
    i = n - 1
    final = {m: {"mean": r["diff"][m]["mean"][i], "std": r["diff"][m]["std"][i]}
             for m in ("success_rate", "nav_time", "return")}
    stds = [_num(v) for v in r["diff"]["success_rate"]["std"][:n]]
    stds = [v for v in stds if math.isfinite(v)]
    return {
        "n_seeds": r["n_seeds"], "seeds": r["seeds"], "window": r["window"], "windows": n,
        "final_episodes": _episode_range(r, i), "final": final,
        "worst_success": worst_window(r, "success_rate"),
        "worst_nav_time": worst_window(r, "nav_time"),  # the paper's other sign of a dip
        "success_std_mean_over_windows": sum(stds) / len(stds) if stds else None,
        "base_checksums": r.get("base_checksums", []),
    }


def orderings(summary: Mapping[str, Mapping[str, Mapping[str, Any]]],
              tasks: Sequence[str]) -> dict[str, dict[str, Any]]:
    """The paper's orderings per task from `summary[method][task]` (see module doc); never assumed."""
    out: dict[str, dict[str, Any]] = {}
    for t in tasks:
        d = summary.get(DSRL, {}).get(t)
        res: dict[str, Any] = {}
        # (a) DSRL's worst window within 5 points of the base
        if d is None or d["worst_success"]["mean"] is None:
            res["a"] = {"verdict": NOT_MEASURABLE, "why": f"no finished {DSRL} run on {t}"}
        else:
            w = d["worst_success"]
            res["a"] = {"verdict": HELD if w["mean"] >= -MAX_DROP - 1e-12 else NOT_HELD,
                        "dsrl_worst": w["mean"], "episodes": w["mean_episodes"],
                        "worst_single_seed": w["seed_value"], "worst_seed": w["seed"],
                        "threshold": -MAX_DROP}
        # (b) residual RL and DPPO dip below DSRL's worst and below -5 points
        per: dict[str, Any] = {}
        for m in DIPPING:
            s = summary.get(m, {}).get(t)
            if d is None or d["worst_success"]["mean"] is None:
                per[m] = {"verdict": NOT_MEASURABLE, "why": f"no finished {DSRL} run on {t}"}
            elif s is None or s["worst_success"]["mean"] is None:
                per[m] = {"verdict": NOT_MEASURABLE, "why": f"no finished {m} run on {t}"}
            else:
                w, dw = s["worst_success"], d["worst_success"]["mean"]
                held = w["mean"] < dw and w["mean"] < -MAX_DROP
                per[m] = {"verdict": HELD if held else NOT_HELD, "worst": w["mean"],
                          "episodes": w["mean_episodes"], "dsrl_worst": dw,
                          "worst_single_seed": w["seed_value"], "worst_seed": w["seed"],
                          "worst_nav_time": s["worst_nav_time"]["mean"],  # context, not judged
                          "worst_nav_time_episodes": s["worst_nav_time"]["mean_episodes"]}
        res["b"] = {"verdict": _combine([p["verdict"] for p in per.values()]), "methods": per}
        # (c) Policy Decorator's spread over seeds larger than DSRL's
        p = summary.get(DECORATOR, {}).get(t)
        if d is None or p is None:
            res["c"] = {"verdict": NOT_MEASURABLE,
                        "why": f"no finished {DSRL if d is None else DECORATOR} run on {t}"}
        elif min(d["n_seeds"], p["n_seeds"]) < 2:
            res["c"] = {"verdict": NOT_MEASURABLE, "why": "a spread over seeds needs >= 2 seeds each"}
        else:
            fd, fp = d["final"]["success_rate"]["std"], p["final"]["success_rate"]["std"]
            md, mp = d["success_std_mean_over_windows"], p["success_std_mean_over_windows"]
            held = fp is not None and fd is not None and md is not None and mp is not None \
                and fp > fd and mp > md
            res["c"] = {"verdict": HELD if held else NOT_HELD,
                        "final_std": {DECORATOR: fp, DSRL: fd},
                        "mean_std_over_windows": {DECORATOR: mp, DSRL: md}}
        out[t] = res
    return out


def _combine(verdicts: Sequence[str]) -> str:
    """All held -> held; any measured failure -> did not hold; otherwise not measurable."""
    if NOT_HELD in verdicts:
        return NOT_HELD
    return HELD if verdicts and all(v == HELD for v in verdicts) else NOT_MEASURABLE


# ---------------------------------------------------------------------------------------------------------
# outputs
# ---------------------------------------------------------------------------------------------------------
def _pm(e: Mapping[str, Any], scale: float = 1.0, digits: int = 3) -> str:
    m, s = e.get("mean"), e.get("std")
    if m is None:
        return "–"
    return f"{scale * m:+.{digits}f}" + ("" if s is None else f" ± {scale * s:.{digits}f}")


def _pt(v: Any) -> str:
    return "–" if v is None else f"{100 * v:+.1f}"


def summary_markdown(summary: Mapping[str, Mapping[str, Any]], tasks: Sequence[str],
                     notes: Sequence[str]) -> str:
    lines = ["Differences from the paired unsteered base (adapted − base); mean ± std over seeds. "
             "Success in points (percentage points), nav time in s. Worst window: the lowest window "
             "Δ success of the seed mean, and of any single seed, with its episodes (numbered from 0).", "",
             "| task | method | seeds | final episodes | Δ success [pt] | Δ nav time [s] | Δ return | "
             "worst Δ success, seed mean [pt] (episodes) | worst Δ success, one seed [pt] (seed, episodes) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for t in tasks:
        for m, per_task in summary.items():
            s = per_task.get(t)
            if s is None:
                lines.append(f"| {t} | {m} | 0 | – | – | – | – | – | – |")
                continue
            f, w = s["final"], s["worst_success"]
            fe = s["final_episodes"]
            lines.append(
                f"| {t} | {m} | {s['n_seeds']} | {fe[0]}–{fe[1]} | {_pm(f['success_rate'], 100, 1)} | "
                f"{_pm(f['nav_time'], 1, 2)} | {_pm(f['return'])} | {_pt(w['mean'])} "
                f"({_rng(w['mean_episodes'])}) | {_pt(w['seed_value'])} (seed {w['seed']}, "
                f"{_rng(w['seed_episodes'])}) |")
    if notes:
        lines += ["", "Notes:", *[f"- {n}" for n in notes]]
    return "\n".join(lines) + "\n"


def _rng(r: Sequence[int] | None) -> str:
    return "–" if not r else f"{r[0]}–{r[1]}"


def orderings_markdown(result: Mapping[str, Mapping[str, Any]]) -> str:
    lines = ["Orderings of Fig. per_eval_sim (Sec. V-C 1), per task:",
             "(a) DSRL's worst window Δ success (seed mean) >= −5 points;",
             "(b) residual RL and DPPO dip below DSRL's worst window and below −5 points;",
             "(c) Policy Decorator's spread over seeds (std of final-window Δ success, and the mean "
             "std over windows) is larger than DSRL's.", "",
             "| task | (a) | (b) | (c) |", "|---|---|---|---|"]
    for t, r in result.items():
        a = r["a"]
        a_txt = a["verdict"] + (f": worst {_pt(a['dsrl_worst'])} pt ({_rng(a['episodes'])})"
                                if "dsrl_worst" in a else f" ({a['why']})")
        parts = []
        for m, p in r["b"]["methods"].items():
            if "worst" not in p:
                parts.append(f"{m} {p['verdict']} ({p['why']})")
                continue
            nav = p["worst_nav_time"]
            parts.append(f"{m} {p['verdict']}: worst {_pt(p['worst'])} pt ({_rng(p['episodes'])})"
                         + ("" if nav is None else f", worst Δ nav time {nav:+.2f} s "
                            f"({_rng(p['worst_nav_time_episodes'])})"))
        c = r["c"]
        if "final_std" in c:
            c_txt = (f"{c['verdict']}: final std {_pt(c['final_std'][DECORATOR]).lstrip('+')} vs "
                     f"{_pt(c['final_std'][DSRL]).lstrip('+')} pt, mean std "
                     f"{_pt(c['mean_std_over_windows'][DECORATOR]).lstrip('+')} vs "
                     f"{_pt(c['mean_std_over_windows'][DSRL]).lstrip('+')} pt")
        else:
            c_txt = f"{c['verdict']} ({c['why']})"
        lines.append(f"| {t} | {a_txt} | {r['b']['verdict']}: {'; '.join(parts)} | {c_txt} |")
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, methods: Sequence[str], tasks: Sequence[str], seeds: Sequence[int],
                  window: int, episodes: int | None) -> dict[str, Any]:
    """Analyse the finished runs under `out` and write the figure, summary and orderings."""
    from socnav_mj.eval.plots import plot_method_comparison

    analyses, notes = analyse_grid(out, methods, tasks, seeds, window, episodes)
    if not any(analyses[m] for m in methods):
        raise CompareError(f"no finished run under {out} for methods {list(methods)}, tasks "
                           f"{list(tasks)}, seeds {list(seeds)}" + (f" ({'; '.join(notes)})"
                                                                    if notes else ""))
    summary = {m: {t: summarise(r) for t, r in analyses[m].items()} for m in methods}
    for t in tasks:
        sums = {c for m in methods for c in summary[m].get(t, {}).get("base_checksums", [])}
        if len(sums) > 1:
            notes.append(f"{t}: runs used different bases (checksums {sorted(sums)}); the paired "
                         "differences stay valid per run, the methods' curves start from different bases")
    order = orderings(summary, tasks)
    figs = plot_method_comparison(analyses, out / "per_eval_sim.png", tasks=tasks)
    meta = {"methods": list(methods), "tasks": list(tasks), "seeds": list(seeds), "window": window,
            "episodes": episodes, "notes": notes}
    atomic_write_json(out / "summary.json", meta | {"summary": summary, "analyses": analyses})
    (out / "summary.md").write_text(summary_markdown(summary, tasks, notes))
    atomic_write_json(out / "orderings.json", meta | {"orderings": order})
    (out / "orderings.md").write_text(orderings_markdown(order))
    return meta | {"figures": [str(p) for p in figs], "orderings": order}


# ---------------------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------------------
def canonical_tasks(tasks: Sequence[str]) -> list[str]:
    """Each task's one recorded name (`canonical_task`: any spelling, one run folder); an unknown
    name is kept as given, for `validate` to report with the others."""
    from socnav_mj.tasknames import canonical_task

    out = []
    for t in tasks:
        try:
            out.append(canonical_task(t))
        except ValueError:
            out.append(t)
    return out


def compare(args: argparse.Namespace) -> dict[str, Any]:
    out = Path(args.out)
    args.tasks = canonical_tasks(args.tasks)
    if len(set(args.tasks)) != len(args.tasks):
        raise CompareError(f"--tasks names one task twice (as {args.tasks})")
    overrides = validate(args.methods, args.tasks, args.robot, args.base, args.set,
                         check_configs=not args.analyse_only)
    report: dict[str, Any] = {}
    if not args.analyse_only:
        if args.episodes is None:
            raise CompareError("--episodes is required unless --analyse-only")
        raw: dict[str, list[str]] = {m: [] for m in args.methods}
        for item in args.set:
            lhs = item.partition("=")[0]
            raw[lhs.partition(".")[0].strip()].append(item.split(".", 1)[1])
        grid = Grid(list(args.methods), list(args.tasks), list(args.seeds), out, args.episodes,
                    args.window, args.robot, args.base, overrides, raw)
        report = run_grid(grid, jobs=args.jobs, progress=not args.no_progress)
    elif not out.is_dir():
        raise CompareError(f"--analyse-only: {out} does not exist (nothing to analyse)")
    try:
        result = write_outputs(out, args.methods, args.tasks, args.seeds, args.window, args.episodes)
    except CompareError as e:
        if args.analyse_only or not (report.get("failed") or report.get("orphans")):
            raise
        result = {"notes": [f"nothing analysed: {e}"], "orderings": {}}  # the failures say why
    return {"out": str(out)} | report | result


def cmd_compare(args: argparse.Namespace) -> int:
    result = compare(args)
    if args.json:
        print(json.dumps(result))
    else:
        for key in ("skipped", "finished"):
            if result.get(key):
                print(f"{key}: {', '.join(e['run'] for e in result[key])}")
        for e in result.get("orphans", []):
            print(f"not resumed: {e['run']}: {e['why']}", file=sys.stderr)
        for e in result.get("failed", []):
            print(f"FAILED {e['run']} (exit {e['rc']}), log {e['log']}:\n{e['tail']}", file=sys.stderr)
        for n in result["notes"]:
            print(f"note: {n}")
        if result["orderings"]:
            print((Path(args.out) / "orderings.md").read_text())
            print(f"wrote {args.out}/per_eval_sim.png/.pdf, summary.md/.json, orderings.md/.json")
    bad = result.get("failed") or result.get("orphans")
    return 1 if bad else 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `compare` to the `socnav-mj` command line."""
    p = subparsers.add_parser("compare", help="run and compare adaptation methods (Fig. per_eval_sim)",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--methods", nargs="+", required=True, action=Distinct,
                   help="adaptation methods of the registry, e.g. dsrl residual policy_decorator dppo")
    p.add_argument("--tasks", nargs="+", required=True, action=Distinct,
                   help="e.g. Circle15 Corridor5Area Corridor5KeepLeft Corridor5KeepRight")
    p.add_argument("--seeds", type=nonneg_int, nargs="+", default=[0, 1, 2], action=Distinct)
    p.add_argument("--episodes", type=positive_int, default=None,
                   help="training episodes per run (required unless --analyse-only)")
    p.add_argument("--out", required=True, help="grid folder: <out>/<method>/<task>/seed_<s>/")
    p.add_argument("--window", type=positive_int, default=100, help="episodes per window (paper: 100)")
    p.add_argument("--robot", default="mecanum")
    p.add_argument("--base", default=None, help="base policy checkpoint (default: the shipped one)")
    p.add_argument("--jobs", type=positive_int, default=1, help="runs in parallel (one process each)")
    p.add_argument("--analyse-only", action="store_true", help="only analyse the finished runs")
    p.add_argument("--set", action="append", default=[], metavar="METHOD.KEY=VALUE",
                   help="a method's hyperparameter, e.g. --set dsrl.noise_bound=3.0")
    p.add_argument("--json", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_compare)
    return p


