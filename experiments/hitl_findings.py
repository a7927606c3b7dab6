"""The paper's HITL findings (Sec. VI), checked on the analysis of experiments/hitl_experiment.sh.

    python experiments/hitl_findings.py results/hitl/real_compare

Reads `summary.json` (Fig. real_compare's windows: Δ = adapted − paired base on the same link) and
writes `findings.{json,md}` next to it, one verdict per statement, held or not, with the numbers:
(1) DSRL keeps the base's success: its worst window Δ success >= −5 points, on each task;
(2) DSRL keeps the navigation time: its worst window Δ navigation time <= +1 s (four control periods);
(3) Policy Decorator's success drops on keep-left: its worst window below DSRL's and below −5 points;
(4) Policy Decorator is slower on both tasks: its mean Δ navigation time over the windows above DSRL's;
(5) DSRL improves the return over the base throughout: Δ return > 0 in every window;
(6) Policy Decorator's return is higher than DSRL's here (the paper's observation, which it puts down to
    the lower top speed narrowing the diffusion policy's choices): its mean Δ return above DSRL's.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

SUCCESS_MARGIN = -0.05  # the simulation comparison's margin (a): 5 points
NAV_MARGIN = 1.0  # s


def _series(analysis: dict, metric: str) -> list[float]:
    return [v for v in analysis["diff"][metric]["mean"] if v is not None]


def _mean(xs: list[float]) -> float:
    return sum(xs) / len(xs) if xs else float("nan")


def findings(summary: dict) -> list[dict]:
    analyses = summary["analyses"]
    dsrl, pd = analyses.get("dsrl", {}), analyses.get("policy_decorator", {})
    rows = []
    for task in summary["tasks"]:
        if task not in dsrl:
            continue
        ds, dn = _series(dsrl[task], "success_rate"), _series(dsrl[task], "nav_time")
        dr = _series(dsrl[task], "return")
        rows.append({"task": task, "finding": "DSRL keeps the base's success",
                     "held": min(ds) >= SUCCESS_MARGIN, "dsrl_worst_success_pt": round(100 * min(ds), 1)})
        rows.append({"task": task, "finding": "DSRL keeps the navigation time",
                     "held": bool(dn) and max(dn) <= NAV_MARGIN,
                     "dsrl_worst_nav_time_s": round(max(dn), 2) if dn else None})
        rows.append({"task": task, "finding": "DSRL improves the return throughout",
                     "held": bool(dr) and min(dr) > 0, "dsrl_lowest_return": round(min(dr), 3)})
        if task not in pd:
            continue
        ps, pn = _series(pd[task], "success_rate"), _series(pd[task], "nav_time")
        pr = _series(pd[task], "return")
        if "KeepLeft" in task:
            rows.append({"task": task, "finding": "Policy Decorator's success drops",
                         "held": min(ps) < min(min(ds), SUCCESS_MARGIN),
                         "pd_worst_success_pt": round(100 * min(ps), 1),
                         "dsrl_worst_success_pt": round(100 * min(ds), 1)})
        rows.append({"task": task, "finding": "Policy Decorator is slower than DSRL",
                     "held": _mean(pn) > _mean(dn), "pd_mean_nav_time_s": round(_mean(pn), 2),
                     "dsrl_mean_nav_time_s": round(_mean(dn), 2)})
        rows.append({"task": task, "finding": "Policy Decorator's return higher than DSRL's",
                     "held": _mean(pr) > _mean(dr), "pd_mean_return": round(_mean(pr), 3),
                     "dsrl_mean_return": round(_mean(dr), 3)})
    return rows


def main(argv: list[str]) -> int:
    out = Path(argv[0] if argv else "results/hitl/real_compare")
    if not (out / "summary.json").is_file():
        print(f"hitl_findings: {out / 'summary.json'} does not exist: run "
              "`bash experiments/hitl_experiment.sh analyse` first", file=sys.stderr)
        return 2
    summary = json.loads((out / "summary.json").read_text())
    rows = findings(summary)
    (out / "findings.json").write_text(json.dumps({"episodes": summary["episodes"],
                                                   "window": summary["window"], "findings": rows}, indent=1) + "\n")
    lines = [f"Paper Sec. VI findings on the HITL runs ({summary['episodes']} episodes, windows of "
             f"{summary['window']}; Δ against the base on the same link)", "",
             "| task | finding | held | numbers |", "|---|---|---|---|"]
    for r in rows:
        nums = ", ".join(f"{k} {v}" for k, v in r.items() if k not in ("task", "finding", "held"))
        lines.append(f"| {r['task']} | {r['finding']} | {'yes' if r['held'] else 'no'} | {nums} |")
    (out / "findings.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
