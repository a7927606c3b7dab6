"""The paper's evaluation protocol for online adaptation (Sec. V-C, Fig. per_eval_sim / real_compare).

Per-episode training logs -> window averages -> differences from the base -> mean +- std over seeds.

- Windows: consecutive, non-overlapping blocks of `window` training episodes (paper: 100; HITL: 50),
  episodes [k W, (k+1) W). A trailing incomplete block is dropped (it would mix fewer episodes into one
  point). With several seeds only the windows every seed completed are used.
- Window metrics (as `socnav_mj.eval.rollout.summarize`): success rate, collision rate, navigation time
  = mean episode time over the window's *successful* episodes (NaN if none; CrowdNav convention),
  return = mean undiscounted episode return, discounted return = mean of sum_t gamma^t r_t (CrowdNav's
  reported "total reward", explorer.py: gamma^(t dt v_pref), the run's own gamma), violation rate =
  violating steps / steps, and the share of episodes with at least one violation.
- Base reference (our choice, documented in socnav_mj.pipeline.adapt): *paired*. The unsteered base runs
  the same episode seeds as the adapted run, for the same number of episodes, and the same window
  averages are taken; the curve is adapted window minus base window. Pairing removes the
  scenario-to-scenario variance (both see identical crowds) and needs no separate evaluation suite.
  `differences` also accepts a constant base (e.g. a fixed test-suite evaluation) for other logs.
- Across seeds: mean and sample standard deviation (ddof = 1; 0 for a single seed), NaN-aware. Seeds
  without one complete window are left out (listed in `seeds_without_a_window`).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

#: window metrics; "diff_sign" +1 where larger is better, -1 where smaller is better
METRICS: dict[str, dict[str, Any]] = {
    "success_rate": {"label": "success rate", "better": +1},
    "nav_time": {"label": "navigation time [s]", "better": -1},
    "return": {"label": "return", "better": +1},
    "discounted_return": {"label": "discounted return", "better": +1},
    "violation_rate": {"label": "violation rate [per step]", "better": -1},
    "violating_episodes": {"label": "episodes with a violation", "better": -1},
    "collision_rate": {"label": "collision rate", "better": -1},
}
PAPER_METRICS = ("success_rate", "nav_time", "return")
MAX_SUCCESS_DROP = 0.05  # preservation: success never more than 5 points below the base in any window
VIOLATION_RATIO = 0.5  # adaptation: convention violations cut by half or more

Log = Mapping[str, np.ndarray]


def read_log(path: str | Path) -> dict[str, np.ndarray]:
    """An episodes CSV as float arrays per column (non-numeric columns are skipped)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out: dict[str, np.ndarray] = {}
    for key in rows[0].keys() if rows else []:
        try:
            out[key] = np.array([float(r[key]) if r[key] != "" else math.nan for r in rows])
        except ValueError:
            continue
    return out


def window_metrics(log: Log, window: int) -> dict[str, np.ndarray]:
    """Per complete window of `window` episodes: every entry of METRICS, arrays of shape (n_windows,).

    `log` needs per-episode `success`, `collision`, `nav_time`, `return`, `violation_steps`, `steps`;
    `discounted_return` is NaN where the log has no such column.
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    n = len(log["success"]) // window
    out: dict[str, np.ndarray] = {k: np.full(n, math.nan) for k in METRICS}
    for k in range(n):
        sl = slice(k * window, (k + 1) * window)
        succ = np.asarray(log["success"][sl]) > 0.5
        viol = np.asarray(log["violation_steps"][sl], dtype=float)
        steps = np.asarray(log["steps"][sl], dtype=float)
        out["success_rate"][k] = succ.mean()
        out["collision_rate"][k] = (np.asarray(log["collision"][sl]) > 0.5).mean()
        out["nav_time"][k] = np.asarray(log["nav_time"][sl])[succ].mean() if succ.any() else math.nan
        out["return"][k] = np.asarray(log["return"][sl]).mean()
        if "discounted_return" in log:
            out["discounted_return"][k] = np.asarray(log["discounted_return"][sl]).mean()
        out["violation_rate"][k] = viol.sum() / max(steps.sum(), 1.0)
        out["violating_episodes"][k] = (viol > 0).mean()
    return out


def differences(adapted: Mapping[str, np.ndarray], base: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """adapted - base per metric; base entries may be window arrays (paired) or scalars (fixed)."""
    out = {}
    for k, a in adapted.items():
        b = np.asarray(base[k], dtype=float)
        a = np.asarray(a, dtype=float)
        out[k] = a - (b[: len(a)] if b.ndim else b)
    return out


def across_seeds(per_seed: Sequence[Mapping[str, np.ndarray]]) -> dict[str, dict[str, np.ndarray]]:
    """Mean and sample std (ddof 1, NaN-aware) over seeds, truncated to the common window count."""
    if not per_seed:
        raise ValueError("no seeds to aggregate")
    n = min(len(next(iter(s.values()))) for s in per_seed)
    out: dict[str, dict[str, np.ndarray]] = {}
    for k in per_seed[0]:
        stack = np.stack([np.asarray(s[k], dtype=float)[:n] for s in per_seed])  # (S, n)
        count = np.sum(np.isfinite(stack), axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(count > 0, np.nansum(stack, axis=0) / np.maximum(count, 1), math.nan)
            sq = np.nansum((stack - mean) ** 2, axis=0)
            std = np.where(count > 1, np.sqrt(sq / np.maximum(count - 1, 1)), np.where(count == 1, 0.0, math.nan))
        out[k] = {"mean": mean, "std": std, "n": count}
    return out


def seed_of(seed_dir: str | Path) -> int:
    """The seed number s of a `seed_<s>` run folder (ValueError naming the folder for any other name)."""
    prefix, _, number = Path(seed_dir).name.partition("_")
    if prefix != "seed" or not number.isdigit():
        raise ValueError(f"{seed_dir} is not a seed_<number> run folder")
    return int(number)


def seed_dirs(run_dir: str | Path) -> list[Path]:
    """`seed_<s>` folders of an adapt run directory with an episodes.csv, in seed order."""
    dirs = [p for p in Path(run_dir).glob("seed_*") if (p / "episodes.csv").is_file()]
    return sorted(dirs, key=seed_of)


def _convention(seed_dir: Path) -> str:
    try:
        cfg = json.loads((seed_dir / "config.json").read_text())
        return str(cfg["task_config"]["reward"]["convention"])
    except (OSError, KeyError, ValueError):
        return "unknown"


def analyse_run(run_dir: str | Path, window: int = 100, task: str | None = None,
                seeds: Sequence[int] | None = None) -> dict[str, Any]:
    """The protocol for one method x task run directory (all seeds, or only `seeds`): JSON-friendly dict.

    Keys: window, n_seeds, episodes (window end per point), adapted / base / diff (per metric, mean and
    std over seeds per window), per_seed_diff, final (last window: adapted, base, diff), checks.
    """
    dirs = seed_dirs(run_dir)
    if seeds is not None:
        dirs = [d for d in dirs if seed_of(d) in seeds]
    if not dirs:
        raise ValueError(f"no seed_<s>/episodes.csv under {run_dir}" + (f" for seeds {list(seeds)}" if seeds else ""))
    ad_w, base_w, diff_w, short = [], [], [], []
    for d in list(dirs):
        a = window_metrics(read_log(d / "episodes.csv"), window)
        if len(a["return"]) == 0:  # not one complete window yet (a run still going or cut short)
            short.append(seed_of(d))
            dirs.remove(d)
            continue
        ad_w.append(a)
        base_log = read_log(d / "base_episodes.csv") if (d / "base_episodes.csv").is_file() else {}
        if base_log:  # a run without base reference (`--no-base-reference`) has only the header
            b = window_metrics(base_log, window)
            n = min(len(a["return"]), len(b["return"]))
            base_w.append({k: v[:n] for k, v in b.items()})
            diff_w.append(differences({k: v[:n] for k, v in a.items()}, base_w[-1]))
    if not dirs:
        raise ValueError(f"no seed under {run_dir} has a complete window of {window} episodes yet")
    adapted = across_seeds(ad_w)
    n_win = len(adapted["return"]["mean"])
    result: dict[str, Any] = {
        "run_dir": str(run_dir), "task": task, "window": window, "n_seeds": len(dirs),
        "seeds": [seed_of(d) for d in dirs],
        "seeds_without_a_window": short,
        "convention": _convention(dirs[0]),
        "episodes": [(k + 1) * window for k in range(n_win)],
        "adapted": _tolist(adapted),
    }
    if diff_w and len(diff_w) == len(dirs):
        result["base"] = _tolist(across_seeds(base_w))
        result["diff"] = _tolist(across_seeds(diff_w))
        result["per_seed_diff"] = [{k: v.tolist() for k, v in d.items()} for d in diff_w]
        n_win = min(n_win, len(result["diff"]["return"]["mean"]))
        result["episodes"] = result["episodes"][:n_win]
    result["final"] = _final(result) if n_win else {}
    result["checks"] = checks(result) if n_win and "diff" in result else {}
    return result


def _tolist(agg: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, dict[str, list[float]]]:
    return {k: {s: [None if not np.isfinite(x) else float(x) for x in np.asarray(v, float)]
                for s, v in d.items()} for k, d in agg.items()}


def _final(r: Mapping[str, Any]) -> dict[str, Any]:
    """Last complete window: adapted and base means, and the difference mean +- std over seeds."""
    out: dict[str, Any] = {"episodes": r["episodes"][-1] if r["episodes"] else None}
    for k in METRICS:
        entry = {"adapted": r["adapted"][k]["mean"][len(r["episodes"]) - 1]}
        if "diff" in r:
            i = len(r["episodes"]) - 1
            entry |= {"base": r["base"][k]["mean"][i], "diff": r["diff"][k]["mean"][i],
                      "diff_std": r["diff"][k]["std"][i]}
        out[k] = entry
    return out


def checks(r: Mapping[str, Any]) -> dict[str, Any]:
    """The issue's targets on one analysed run.

    All tasks: success never more than 5 points below the base in any window (seed mean; the worst
    single seed is reported too). Convention tasks: final-window violation rate <= 0.5 x the base's.
    No-convention tasks (Circle15): final return above the base's, success >= and nav time <= the base's.
    "Return" is checked both ways, because the paper does not define it: undiscounted (`return_rises`)
    and discounted (`discounted_return_rises`, CrowdNav's reported total reward and DSRL's objective).
    """
    d = r["diff"]
    succ = np.asarray(d["success_rate"]["mean"], float)  # None (a NaN in JSON form) -> NaN
    worst_seed = min(min(s["success_rate"]) for s in r["per_seed_diff"]) if r["per_seed_diff"] else None
    out: dict[str, Any] = {
        "min_window_success_diff": float(np.nanmin(succ)),
        "min_window_success_diff_worst_seed": worst_seed,
        "success_preserved": bool(np.nanmin(succ) >= -MAX_SUCCESS_DROP - 1e-12),
    }
    f = r["final"]
    if r.get("convention") not in ("none", "unknown"):
        base_v, ad_v = f["violation_rate"]["base"], f["violation_rate"]["adapted"]
        # a base that never violates leaves nothing to halve: the target is then "still none" (None ratio)
        out["final_violation_ratio"] = ad_v / base_v if base_v else None
        out["violation_halved"] = bool(ad_v <= VIOLATION_RATIO * base_v) if base_v else ad_v == 0
    else:
        nav = f["nav_time"]["diff"]
        out["final_return_diff"] = f["return"]["diff"]
        out["return_rises"] = bool(f["return"]["diff"] > 0)
        disc = f["discounted_return"]["diff"]
        out["final_discounted_return_diff"] = disc
        out["discounted_return_rises"] = None if disc is None or not math.isfinite(disc) else bool(disc > 0)
        out["final_success_ok"] = bool(f["success_rate"]["diff"] >= 0)
        # no successful episode in the final window (either side): nav time is undefined, not "worse"
        out["final_nav_time_ok"] = None if nav is None else bool(nav <= 0)
    return out


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:+.{digits}f}" if isinstance(v, float) else str(v)


def format_final(result: Mapping[str, Any]) -> str:
    """Human summary of `adapt`'s result (final window, differences from the base, checks)."""
    final, lines = result.get("final") or {}, []
    if not final:
        return "no complete window yet"
    lines.append(f"final window (episodes {final['episodes'] - result['window'] + 1}..{final['episodes']}):")
    for k in ("success_rate", "nav_time", "return", "discounted_return", "violation_rate", "collision_rate"):
        e = final[k]
        a = "-" if e["adapted"] is None else f"{e['adapted']:.3f}"
        if "diff" not in e:  # no base reference: the adapted run alone
            lines.append(f"  {k:<16} adapted {a:>8}")
            continue
        b = "-" if e.get("base") is None else f"{e['base']:.3f}"
        lines.append(f"  {k:<16} adapted {a:>8}  base {b:>8}  diff {_fmt(e.get('diff'))} "
                     f"+- {_fmt(e.get('diff_std')).lstrip('+')}")
    for k, v in (result.get("checks") or {}).items():
        lines.append(f"  check {k}: {v if not isinstance(v, float) else round(v, 3)}")
    return "\n".join(lines)


def summary_markdown(analyses: Mapping[str, Mapping[str, Any]]) -> str:
    """Markdown table: one row per task (final window diffs mean +- std, targets)."""
    head = ("| task | seeds | episodes | Δ success | Δ nav time [s] | Δ return | Δ discounted return | "
            "violation rate (base → adapted) | min-window Δ success | targets |")
    lines = [head, "|" + "---|" * 10]
    for task, r in analyses.items():
        f, c = r.get("final") or {}, r.get("checks") or {}
        if not f or "diff" not in r:
            lines.append(f"| {task} | {r.get('n_seeds', 0)} | - | - | - | - | - | - | - | no complete window |")
            continue

        def pm(k: str, f: Mapping[str, Any] = f) -> str:
            return f"{_fmt(f[k]['diff'])} ± {_fmt(f[k]['diff_std']).lstrip('+')}"

        viol = f["violation_rate"]
        flags = ("success_preserved", "violation_halved", "return_rises", "discounted_return_rises",
                 "final_success_ok", "final_nav_time_ok")
        targets = ", ".join(f"{k}={'n/a' if c[k] is None else 'yes' if c[k] else 'NO'}" for k in flags if k in c)
        lines.append(
            f"| {task} | {r['n_seeds']} | {f['episodes']} | {pm('success_rate')} | {pm('nav_time')} | "
            f"{pm('return')} | {pm('discounted_return')} | {viol['base']:.3f} → {viol['adapted']:.3f} | "
            f"{_fmt(c.get('min_window_success_diff'))} | {targets} |"
        )
    return "\n".join(lines) + "\n"
