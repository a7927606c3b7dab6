"""The paper's base-policy comparison (Sec. V-C 3, Fig. base_compare): DSRL's return from each base.

Each `--run LABEL=ROOT` is a `experiments/dsrl_conventions.sh` output root (`ROOT/<task>/seed_<s>/`)
whose runs adapted one base with the same DSRL settings. For every task present, the paper's protocol
(socnav_mj.eval.protocol, windows of `--window` episodes, mean +- std over seeds) is applied and
  <out>/return.png, <out>/success_rate.png   per-task curves, one line per base (plots.plot_base_comparison)
  <out>/summary.json, <out>/summary.md       final-window return of the adapted policy and of the
                                             unsteered base, their difference, success, violations
Runs that differ in DSRL settings (overrides, robot, schedule) from the first one are refused, so the
comparison varies the base only. A label may hold runs from several bases of one kind (the paper's
single-seed QSM condition pools the three single-seed models, one per seed dir); summary.json lists
the base checksum of every seed dir.

    python experiments/base_compare.py --run "multi-seed QSM=runs/dsrl_qsm_nb1" \
        --run "multi-seed SAC=runs/dsrl_sac_nb1" --run "single-seed QSM=runs/dsrl_single_nb1" \
        --out results/dsrl/base_compare --window 50
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.eval.plots import plot_base_comparison  # noqa: E402
from socnav_mj.eval.protocol import analyse_run, seed_dirs, seed_of  # noqa: E402

TASKS = ("Corridor5KeepRight", "Corridor5KeepLeft", "Corridor5Area", "Circle15")


def settings(seed_dir: Path) -> dict:
    """The DSRL settings that must agree across bases (everything but the base itself)."""
    cfg = json.loads((seed_dir / "config.json").read_text())
    s = dict(cfg["settings"])
    return {"overrides": s.get("overrides"), "robot": s.get("robot"), "method": s.get("method"),
            "update_schedule": s.get("update_schedule"), "base_checksum": cfg["base_checksum"][:16]}


def fmt(m: float | None, s: float | None) -> str:
    return "–" if m is None else f"{m:+.3f}" + ("" if s is None else f" ± {s:.3f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", action="append", required=True, metavar="LABEL=ROOT")
    p.add_argument("--out", default="results/dsrl/base_compare")
    p.add_argument("--window", type=int, default=50)
    p.add_argument("--tasks", nargs="+", default=list(TASKS))
    p.add_argument("--seeds", type=int, nargs="+", default=None,
                   help="only these seeds of every run (default: all; e.g. a 1-seed look at a task)")
    a = p.parse_args()
    runs = {}
    for item in a.run:
        if "=" not in item:
            p.error(f"--run needs LABEL=ROOT, got {item!r}")
        label, root = item.split("=", 1)
        runs[label] = Path(root)
    analyses: dict[str, dict] = {lab: {} for lab in runs}
    reference, bases = None, {}
    for lab, root in runs.items():
        for task in a.tasks:
            dirs = seed_dirs(root / task) if (root / task).is_dir() else []
            if not dirs:
                continue
            for d in dirs:
                st = settings(d)
                bases.setdefault(lab, {})[f"{task}/{d.name}"] = st.pop("base_checksum")
                reference = reference or st
                if st != reference:
                    sys.exit(f"{d}: DSRL settings {st} differ from the first run's {reference}")
            if a.seeds is not None and not any(seed_of(d) in a.seeds for d in dirs):
                continue
            analyses[lab][task] = analyse_run(root / task, window=a.window, task=task, seeds=a.seeds)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for metric in ("return", "success_rate"):
        plot_base_comparison(analyses, out / f"{metric}.png", metric=metric)
    rows = ["| task | base | seeds | episodes | adapted return | base return | Δ return | Δ success | "
            "violation rate (base → adapted) |", "|---|---|---|---|---|---|---|---|---|"]
    table = {}
    for task in a.tasks:
        for lab in runs:
            r = analyses[lab].get(task)
            if not r or not r.get("episodes") or "diff" not in r:
                continue
            i = len(r["episodes"]) - 1

            def at(part: str, metric: str, r: dict = r, i: int = i) -> tuple[float, float]:
                return r[part][metric]["mean"][i], r[part][metric]["std"][i]

            entry = {part: {m: at(part, m) for m in ("return", "success_rate", "violation_rate", "nav_time")}
                     for part in ("adapted", "base", "diff")}
            table.setdefault(task, {})[lab] = {"n_seeds": r["n_seeds"], "episodes": r["episodes"][-1], **entry}
            viol = (f"{at('base', 'violation_rate')[0]:.3f} → {at('adapted', 'violation_rate')[0]:.3f}"
                    if r.get("convention") not in (None, "none", "unknown") else "")
            rows.append(f"| {task} | {lab} | {r['n_seeds']} | {r['episodes'][-1]} | {fmt(*at('adapted', 'return'))} | "
                        f"{fmt(*at('base', 'return'))} | {fmt(*at('diff', 'return'))} | "
                        f"{fmt(*at('diff', 'success_rate'))} | {viol} |")
    (out / "summary.md").write_text(
        f"Final window of {a.window} episodes; mean ± std over seeds. Settings: {reference}. "
        f"Bases (checksum prefixes): { {lab: sorted(set(v.values())) for lab, v in bases.items()} }\n\n" + "\n".join(rows) + "\n")
    (out / "summary.json").write_text(json.dumps({"window": a.window, "seeds": a.seeds, "settings": reference, "bases": bases,
                                                  "runs": {k: str(v) for k, v in runs.items()},
                                                  "final": table, "analyses": analyses}, indent=1))
    print("\n".join(rows))


if __name__ == "__main__":
    main()
