"""Figures and summaries of the adaptation protocol (paper Fig. per_eval_sim and per_eval_traj_sim).

- `plot_learning_curves`: one panel per metric (rows) x task (columns); the seed mean of the paired
  difference from the base as a line, +- one standard deviation across seeds as a band, 0 = the base.
- `plot_trajectories`: for each task, 3 episodes from the final window, base and adapted side by side;
  robot black, pedestrians coloured (the scene's colours), the designated-area boundary (|x| = 2.5 m)
  dotted. Episode choice (`select_episodes`) never looks at the adapted outcome: in convention tasks
  the first 3 final-window episodes where the *base* broke the convention, in the others the first 3
  where the base did not succeed, filled up with the first remaining episodes.
- `write_summary`: the analyses as JSON and a markdown table (socnav_mj.eval.protocol.summary_markdown).
Matplotlib runs headless (Agg).
"""

from __future__ import annotations

import json
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from socnav_mj.eval.protocol import METRICS, read_log, summary_markdown  # noqa: E402
from socnav_mj.suite.socnav import PEDESTRIAN_COLORS  # noqa: E402

CURVE_METRICS = ("success_rate", "nav_time", "return", "violation_rate")
DSRL_COLOR = "#d62728"



def _seeds(n: int) -> str:
    """A legend's seed count ("1 seed", "5 seeds")."""
    return f"{n} seed" if n == 1 else f"{n} seeds"


def _save(fig, out: str | Path) -> Path:
    """Lay out, write and close a figure; returns its path."""
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out

def plot_learning_curves(
    analyses: Mapping[str, Mapping[str, Any]],
    out: str | Path,
    metrics: Sequence[str] = CURVE_METRICS,
    label: str = "DSRL",
    color: str = DSRL_COLOR,
) -> Path:
    """Differences from the base per window, mean line + std band over seeds; returns the PNG path."""
    tasks = list(analyses)
    fig, axes = plt.subplots(len(metrics), len(tasks), figsize=(max(3.2 * len(tasks), 4.5), 2.3 * len(metrics)),
                             squeeze=False, sharex="col")
    for j, task in enumerate(tasks):
        r = analyses[task]
        x = np.asarray(r.get("episodes", []), float)
        for i, m in enumerate(metrics):
            ax = axes[i][j]
            ax.axhline(0.0, color="0.3", lw=0.8, ls="--")
            if "diff" in r and len(x):
                mean = np.asarray(r["diff"][m]["mean"], float)[: len(x)]  # None -> NaN
                std = np.asarray(r["diff"][m]["std"], float)[: len(x)]
                ax.plot(x, mean, color=color, lw=1.6, marker="o" if len(x) < 12 else None, ms=3, label=label)
                ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2, lw=0)
            if i == 0:
                n = r.get("n_seeds", 0)
                ax.set_title(f"{task} ({n} seed{'s' if n != 1 else ''})", fontsize=9)
            if j == 0:
                ax.set_ylabel(f"Δ {METRICS[m]['label']}", fontsize=8)
            if i == len(metrics) - 1:
                ax.set_xlabel(f"episode (mean over {r.get('window', '?')})", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle("Difference from the base diffusion policy (0 = base)", fontsize=10)
    return _save(fig, out)


def select_episodes(seed_dir: str | Path, k: int = 3, window: int = 100) -> list[int]:
    """k episode indices of the final window with recorded trajectories (rule in the module doc)."""
    seed_dir = Path(seed_dir)
    recorded = sorted(int(p.stem.split("_")[1]) for p in (seed_dir / "traj").glob("adapted_*.npz")
                      if (seed_dir / "traj" / f"base_{p.stem.split('_')[1]}.npz").exists())
    if not recorded:
        return []
    last = recorded[-1]
    final = [e for e in recorded if e > last - window]
    base = read_log(seed_dir / "base_episodes.csv")
    convention = "none"
    cfg_path = seed_dir / "config.json"
    if cfg_path.exists():
        convention = json.loads(cfg_path.read_text())["task_config"]["reward"]["convention"]
    by_ep = {int(e): i for i, e in enumerate(base["episode"])}

    def interesting(e: int) -> bool:
        i = by_ep.get(e)
        if i is None:
            return False
        return base["violation_steps"][i] > 0 if convention != "none" else base["success"][i] < 0.5

    chosen = [e for e in final if interesting(e)][:k]
    chosen += [e for e in final if e not in chosen][: k - len(chosen)]
    return sorted(chosen)


def load_traj(seed_dir: str | Path, kind: str, episode: int) -> dict[str, np.ndarray]:
    with np.load(Path(seed_dir) / "traj" / f"{kind}_{episode:05d}.npz") as z:
        return {k: z[k] for k in z.files}


#: the simulated tasks' goal and plot extent (m); the HITL task passes its own (scaled) ones
SIM_GOAL = (0.0, 4.0)
SIM_EXTENT = ((-5.0, 5.0), (-5.5, 5.5))


def _draw_episode(ax: Any, traj: Mapping[str, np.ndarray], area: float | None, title: str,
                  goal: tuple[float, float] = SIM_GOAL,
                  extent: tuple[tuple[float, float], tuple[float, float]] = SIM_EXTENT,
                  floor: tuple[float, float] | None = None) -> None:
    peds = np.asarray(traj["pedestrians"])  # (T+1, N, 2)
    for i in range(peds.shape[1]):
        p = peds[:, i]
        jumps = np.where(np.linalg.norm(np.diff(p, axis=0), axis=1) > 2.0)[0] + 1  # corridor re-entries
        color = PEDESTRIAN_COLORS[i % len(PEDESTRIAN_COLORS)]
        for seg in np.split(p, jumps):
            ax.plot(seg[:, 0], seg[:, 1], color=color, lw=1.0, alpha=0.8)
        ax.plot(p[-1, 0], p[-1, 1], "o", color=color, ms=3)
    robot = np.asarray(traj["robot"])
    ax.plot(robot[:, 0], robot[:, 1], color="black", lw=2.0)
    ax.plot(robot[0, 0], robot[0, 1], "ks", ms=4)
    ax.plot(robot[-1, 0], robot[-1, 1], "k*", ms=7)
    ax.plot(*goal, "x", color="0.4", ms=6)
    if area is not None:
        for x in (-area, area):
            ax.axvline(x, color="black", ls=":", lw=1.2)
    if floor is not None:  # the allowed floor of a HITL run (width x length, centred)
        w, length = floor
        ax.add_patch(plt.Rectangle((-w / 2, -length / 2), w, length, fill=False, ls="--",
                                   lw=1.0, ec="0.5"))
    ax.set_xlim(*extent[0])
    ax.set_ylim(*extent[1])
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)
    ax.set_title(title, fontsize=7)


def _outcome(traj: Mapping[str, np.ndarray]) -> str:
    if bool(traj["success"]):
        res = f"success {float(traj['nav_time']):.1f} s"
    else:
        res = "collision" if bool(traj["collision"]) else "timeout"
    return f"{res}, {int(traj['violation_steps'])} viol."


def plot_trajectories(
    rows: Sequence[tuple[str, str | Path, Sequence[int]]],
    out: str | Path,
    area_half_width: Mapping[str, float | None] | None = None,
    *,
    method: str = "DSRL",
    goal: tuple[float, float] = SIM_GOAL,
    extent: tuple[tuple[float, float], tuple[float, float]] = SIM_EXTENT,
    floor: tuple[float, float] | None = None,
) -> Path:
    """rows = (task label, seed dir, episodes); base and adapted (`method`) per episode, side by
    side. `goal`, `extent` and `floor` place a task other than the simulated ones (the HITL
    task's scaled route and its allowed floor)."""
    rows = [r for r in rows if r[2]]
    if not rows:
        raise ValueError("no recorded trajectories to plot")
    k = max(len(r[2]) for r in rows)
    fig, axes = plt.subplots(len(rows), 2 * k, figsize=(1.9 * 2 * k, 2.3 * len(rows)), squeeze=False)
    for i, (task, seed_dir, episodes) in enumerate(rows):
        area = (area_half_width or {}).get(task)
        for j in range(k):
            for c, kind in enumerate(("base", "adapted")):
                ax = axes[i][2 * j + c]
                if j >= len(episodes):
                    ax.axis("off")
                    continue
                t = load_traj(seed_dir, kind, episodes[j])
                name = "base" if kind == "base" else method
                _draw_episode(ax, t, area, f"{task} ep {episodes[j]} {name}\n{_outcome(t)}",
                              goal, extent, floor)
    drawn = any((area_half_width or {}).get(r[0]) for r in rows)
    title = ("Robot (black, square = start, star = end, x = goal) and pedestrians (coloured)"
             + ("; dotted: designated area |x| = 2.5 m" if drawn else "")
             + ("; dashed: the allowed floor" if floor is not None else ""))
    fig.suptitle(textwrap.fill(title, width=int(14 * fig.get_figwidth())), fontsize=9)  # narrow figures
    return _save(fig, out)


def write_summary(analyses: Mapping[str, Mapping[str, Any]], out_dir: str | Path,
                  name: str = "summary") -> tuple[Path, Path]:
    """`<name>.json` (full analyses) and `<name>.md` (final-window table) in out_dir."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    js, md = out_dir / f"{name}.json", out_dir / f"{name}.md"
    js.write_text(json.dumps(analyses, indent=1) + "\n")
    md.write_text(summary_markdown(analyses))
    return js, md


def plot_base_comparison(
    analyses: Mapping[str, Mapping[str, Mapping[str, Any]]],
    out: str | Path,
    metric: str = "return",
    colors: Sequence[str] = ("#d62728", "#1f77b4", "#2ca02c", "#9467bd"),
) -> Path:
    """Paper Fig. base_compare: the DSRL run's own `metric` per window for each base (one panel per task).

    `analyses[base_label][task]` is an `analyse_run` result. Solid: the adapted policy, mean +- std over
    seeds (band); dashed, same colour: that base left unsteered on the same episode seeds (the paired
    reference), so a reader sees both where each base starts and what DSRL adds to it.
    """
    labels = list(analyses)
    tasks = list(dict.fromkeys(t for lab in labels for t in analyses[lab]))
    fig, axes = plt.subplots(1, len(tasks), figsize=(max(3.4 * len(tasks), 4.5), 3.0), squeeze=False)
    for j, task in enumerate(tasks):
        ax = axes[0][j]
        for lab, color in zip(labels, colors, strict=False):
            r = analyses[lab].get(task)
            if not r:
                continue
            x = np.asarray(r["episodes"], float)

            mean = np.asarray(r["adapted"][metric]["mean"], float)[: len(x)]  # None -> NaN
            std = np.asarray(r["adapted"][metric]["std"], float)[: len(x)]
            ax.plot(x, mean, color=color, lw=1.6, marker="o" if len(x) < 12 else None, ms=3,
                    label=f"{lab} ({_seeds(r['n_seeds'])})")
            ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.18, lw=0)
            if "base" in r:
                ax.plot(x, np.asarray(r["base"][metric]["mean"], float)[: len(x)], color=color, lw=1.0, ls="--")
        ax.set_title(task, fontsize=9)
        window = next(analyses[lab][task]["window"] for lab in labels if task in analyses[lab])
        ax.set_xlabel(f"episode (mean over {window})", fontsize=8)
        if j == 0:
            ax.set_ylabel(METRICS[metric]["label"], fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="best")
    sep = "\n" if len(tasks) < 2 else " "  # one narrow panel: the title goes on two lines, not off the figure
    fig.suptitle(f"DSRL {METRICS[metric]['label']} by base policy{sep}(solid: adapted, dashed: base unsteered)",
                 fontsize=10)
    return _save(fig, out)


METHOD_COLORS = {"dsrl": DSRL_COLOR, "residual": "#1f77b4", "policy_decorator": "#2ca02c",
                 "dppo": "#9467bd"}
METHOD_LABELS = {"dsrl": "DSRL", "residual": "residual RL", "policy_decorator": "Policy Decorator",
                 "dppo": "DPPO"}


def plot_method_comparison(
    analyses: Mapping[str, Mapping[str, Mapping[str, Any]]],
    out: str | Path,
    tasks: Sequence[str] | None = None,
    metrics: Sequence[str] = ("success_rate", "nav_time", "return"),
    formats: Sequence[str] = ("png", "pdf"),
) -> list[Path]:
    """Paper Fig. per_eval_sim: rows Δ metric, columns tasks, one line per method (mean +- std band).

    `analyses[method][task]` is an `analyse_run` result; a method missing on a task is left out of
    that panel (its legend entry says how many seeds each method has). Written once per format
    (`out` with its suffix replaced); returns the paths.
    """
    methods = list(analyses)
    tasks = list(tasks) if tasks is not None else list(dict.fromkeys(
        t for m in methods for t in analyses[m]))
    fallback = ("#ff7f0e", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
    colors = {m: METHOD_COLORS.get(m, fallback[i % len(fallback)]) for i, m in enumerate(methods)}
    fig, axes = plt.subplots(len(metrics), len(tasks), figsize=(max(3.2 * len(tasks), 4.5),
                             2.3 * len(metrics)), squeeze=False, sharex="col")
    for j, task in enumerate(tasks):
        for i, metric in enumerate(metrics):
            ax = axes[i][j]
            ax.axhline(0.0, color="0.3", lw=0.8, ls="--")
            for m in methods:
                r = analyses[m].get(task)
                if not r or "diff" not in r or not r.get("episodes"):
                    continue
                x = np.asarray(r["episodes"], float)
                mean = np.asarray(r["diff"][metric]["mean"], float)[: len(x)]  # None -> NaN
                std = np.asarray(r["diff"][metric]["std"], float)[: len(x)]
                top = 3 if m == "dsrl" else 2  # the proposed method stays visible where lines meet
                ax.plot(x, mean, color=colors[m], lw=1.5, marker="o" if len(x) < 12 else None, ms=3,
                        label=f"{METHOD_LABELS.get(m, m)} ({_seeds(r['n_seeds'])})", zorder=top)
                ax.fill_between(x, mean - std, mean + std, color=colors[m], alpha=0.18, lw=0)
            if i == 0:
                ax.set_title(task, fontsize=9)
                if ax.get_legend_handles_labels()[0]:
                    ax.legend(fontsize=6, loc="best")
            if j == 0:
                ax.set_ylabel(f"Δ {METRICS[metric]['label']}", fontsize=8)
            if i == len(metrics) - 1:
                window = next((analyses[m][task]["window"] for m in methods if task in analyses[m]), "?")
                ax.set_xlabel(f"episode (mean over {window})", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
    sep = "\n" if len(tasks) < 3 else " "  # narrow figures: two title lines, not off the edges
    one_seed = all(r.get("n_seeds") == 1 for m in methods for r in analyses[m].values())
    band = "one seed, no band" if one_seed else "band: ±1 std over seeds"
    fig.suptitle(f"Difference from the base diffusion policy per method{sep}(0 = base; {band})",
                 fontsize=10)
    fig.tight_layout()
    paths = []
    for fmt in formats:
        path = Path(out).with_suffix(f".{fmt}")
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=120)
        paths.append(path)
    plt.close(fig)
    return paths
