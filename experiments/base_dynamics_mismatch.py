"""Which dynamics profiles cost the holonomic-trained base its success on the mecanum rover.

The shipped base was distilled from experts trained on the ideal holonomic disc; the rover under a
dynamics profile (assets/dynamics/*.toml, "+" composes them) is the mismatch DSRL has to absorb.
This runs the unsteered base (w ~ N(0, I)) through `evaluate_on_seeds`, the path of `socnav-mj
evaluate` and experiments/base_policy_eval.py, on the first N test seeds (the same seeds and, since
the base's noise is re-seeded from each case seed, the same noise in every row), and for each
(task, profile) reports success / collision / timeout / navigation time with standard errors and the
success change against nominal on that task.

The pick (the DSRL run's task and profile) is the largest significant loss among the profiles that
change only the robot's response (`changes_task`); the largest loss over every profile is reported too.

Significance: a row's success differs from nominal when |Δ| > 2 SE_diff, SE_diff =
sqrt(p0 (1 - p0) / n + p1 (1 - p1) / n) (two independent binomials: conservative, since the rows share
seeds and noise). The paired view is reported alongside: the exact McNemar test on the episodes one
row wins and the other loses (p < 0.05). experiments/dynamics_mismatch.py measures the reference
robots (ORCA, straight line) the same way.

    python experiments/base_dynamics_mismatch.py [--episodes 100] [--profiles nominal heavy_payload ...]
    python experiments/base_dynamics_mismatch.py --noise-box 1 --seeds 2150:2200 --out results/mismatch/x.json

`--noise-box` plays the base with DSRL's starting noise instead of N(0, I) (the control for how much of
an adapted run's gain the bounded noise alone gives); `--seeds` evaluates an adaptation run's own cases.

Rows already in the output JSON (same base, seeds) are kept, so a rerun with more --profiles or
--tasks only runs the new ones. Writes results/mismatch/base_profiles.json and .md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import torch

from socnav_mj.eval import evaluate_on_seeds, parse_seeds, suite_seeds
from socnav_mj.policies.base import DEFAULT_BASE, load_base_policy
from socnav_mj.robots.dynamics import load_profile, parse_spec

ROOT = Path(__file__).resolve().parents[1]
PROFILES = ["nominal", "heavy_payload", "low_friction", "derated_motors", "actuation_latency", "hitl_base"]
TASKS = ["Circle15", "Corridor5"]
DEFAULT_OUT = "results/mismatch/base_profiles.json"


class BoxedNoise:
    """The base with w = b tanh(N(0, I)) instead of N(0, I): the distribution DSRL's noise actor
    starts from (noise_bound b, init_log_std "auto" = -log b, so u ~ N(~0, 1/b^2) and w = b tanh(u)
    for b = 1). Evaluating it tells how much of a recovery the box alone gives, before any learning.
    Its `generator` is the base's, so `evaluate_on_seeds` re-seeds it per episode as for the base."""

    name = "base_boxed"

    def __init__(self, base, bound: float) -> None:
        self.base, self.bound = base, bound
        self.generator = base.generator

    def reset(self) -> None:
        self.base.reset()

    def act(self, obs):
        u = torch.randn(1, self.base.action_dim, generator=self.generator) / self.bound
        return self.base.act(obs, noise=(self.bound * torch.tanh(u)).numpy()[0])


def changes_task(profile: str) -> bool:
    """Whether a profile also changes what the task asks of the robot, not only how the robot
    responds: a [dynamics] max_speed is read by the task, which then clips every speed command to
    it (hitl_base: 0.5 m/s against the task's 1 m/s, under a time limit and a crowd made for 1 m/s).
    A success loss there is a different task as much as a dynamics mismatch, so the pick for the
    DSRL run is made among the profiles that leave the task as it is."""
    return any("max_speed" in load_profile(name).get("dynamics", {}) for name in parse_spec(profile)
               if name != "nominal")  # fmt: skip


def binom_se(p: float, n: int) -> float:
    return math.sqrt(p * (1.0 - p) / n)


def mcnemar_p(wins: int, losses: int) -> float:
    """Exact two-sided McNemar p-value: the discordant pairs as Binomial(wins + losses, 1/2)."""
    n = wins + losses
    if n == 0:
        return 1.0
    k = min(wins, losses)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def evaluate_row(task: str, profile: str, base, seeds: list[int], progress: bool) -> dict:
    """One (task, profile) row: the summary, its standard errors and the per-episode outcomes
    as one letter each, s(uccess) c(ollision) t(imeout), so any two rows compare episode by episode."""
    t0 = time.perf_counter()
    dynamics = None if profile == "nominal" else profile
    summary, episodes = evaluate_on_seeds(task, base, seeds, robot="mecanum", dynamics=dynamics,
                                          progress=progress, desc=f"{task}/{profile}")  # fmt: skip
    n = len(episodes)
    nav = [e.nav_time for e in episodes if e.success]
    row = {
        "task": task, "profile": profile, "episodes": n,
        "success_rate": summary["success_rate"], "collision_rate": summary["collision_rate"],
        "timeout_rate": summary["timeout_rate"], "nav_time": summary["nav_time"],
        "return": summary["return"], "tracking_error": summary["tracking_error"],
        "success_se": binom_se(summary["success_rate"], n),
        "collision_se": binom_se(summary["collision_rate"], n),
        "timeout_se": binom_se(summary["timeout_rate"], n),
        "nav_time_se": float(np.std(nav, ddof=1) / math.sqrt(len(nav))) if len(nav) > 1 else None,
        "outcomes": "".join("s" if e.success else "c" if e.collision else "t" for e in episodes),
        "wall_s": round(time.perf_counter() - t0, 1),
    }  # fmt: skip
    return row


def versus_nominal(row: dict, nominal: dict) -> dict:
    """Success change against nominal on the same task, with the two significance views."""
    n = row["episodes"]
    p0, p1 = nominal["success_rate"], row["success_rate"]
    se = math.sqrt(binom_se(p0, n) ** 2 + binom_se(p1, n) ** 2)
    d = np.array([a == "s" for a in row["outcomes"]], int) - np.array([a == "s" for a in nominal["outcomes"]], int)
    wins, losses = int((d > 0).sum()), int((d < 0).sum())
    return {
        "delta_success": p1 - p0, "delta_se": se, "delta_over_se": (p1 - p0) / se if se > 0 else 0.0,
        "paired_se": float(np.std(d, ddof=1) / math.sqrt(n)) if n > 1 else None,
        "gained": wins, "lost": losses, "mcnemar_p": mcnemar_p(wins, losses),
        "significant_loss": bool(p1 - p0 < -2 * se),
    }  # fmt: skip


def fmt(v, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def markdown(result: dict) -> str:
    s = result["seeds"]
    b = result.get("noise_box")
    noise = "w ~ N(0, I)" if b is None else f"w = {b:g} tanh(u), u ~ N(0, I / {b:g}^2) (DSRL's starting noise)"
    lines = [
        f"# The base on the mecanum rover under each dynamics profile ({result['episodes']} "
        f"{'test seeds ' + str(s[0]) + '..' + str(s[1]) if not result.get('seed_spec') else 'seeds ' + ' '.join(result['seed_spec'])})",
        "",
        f"Base `{result['base']}` (checksum `{result['base_checksum'][:12]}`), {noise} re-seeded per "
        "episode from its case seed: every row drives the same cases with the same noise.", "",
        f"`{result['command']}`", "",
        "± is one standard error (binomial for rates, of the mean for navigation time). Δ success is against "
        "nominal on the same task; *significant* = Δ < -2 SE_diff (independent binomials); gained / lost = "
        "episodes this row succeeds and nominal fails / the reverse, with the exact McNemar p.", "",
        "| task | profile | success | collision | timeout | nav time (s) | Δ success | Δ / SE | gained / lost "
        "| McNemar p | significant loss |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in result["rows"]:
        v = r.get("vs_nominal")
        nav = "-" if r["nav_time"] is None else f"{r['nav_time']:.2f} ± {fmt(r['nav_time_se'], 2)}"
        cmp = ("| - | - | - | - | - |" if v is None else
               f"| {v['delta_success']:+.3f} ± {v['delta_se']:.3f} | {v['delta_over_se']:+.1f} | "
               f"{v['gained']} / {v['lost']} | {v['mcnemar_p']:.3g} | {'**yes**' if v['significant_loss'] else 'no'} |")
        lines.append(
            f"| {r['task']} | {r['profile']} | {r['success_rate']:.3f} ± {r['success_se']:.3f} | "
            f"{r['collision_rate']:.3f} ± {r['collision_se']:.3f} | {r['timeout_rate']:.3f} ± "
            f"{r['timeout_se']:.3f} | {nav} {cmp}"
        )  # fmt: skip
    lines.append("")
    for label, key in (("every profile", "largest_loss"), ("profiles that leave the task as it is", "pick")):
        w = result.get(key)
        if w is None:
            continue
        kind = "significant loss" if w["significant_loss"] else "loss (none beyond 2 SE_diff)"
        lines.append(f"- Largest {kind}, {label}: {w['task']} / {w['profile']}, success "
                     f"{w['delta_success']:+.3f} ({w['delta_over_se']:+.1f} SE_diff, McNemar p = {w['mcnemar_p']:.3g}).")
    task_changes = sorted({r["profile"] for r in result["rows"] if r["changes_task"]})
    if task_changes:
        verb = "caps" if len(task_changes) == 1 else "cap"
        lines.append(f"- {', '.join(task_changes)} {verb} the task's speed command ([dynamics] max_speed): a "
                     "different task as much as a dynamics mismatch, left out of the pick.")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, default=DEFAULT_BASE)
    ap.add_argument("--episodes", type=int, default=100, help="first N test seeds")
    ap.add_argument("--seeds", nargs="+", default=None, metavar="SPEC",
                    help="case seeds instead of the test suite (e.g. an adaptation run's 2000:2200)")
    ap.add_argument("--tasks", nargs="+", default=TASKS)
    ap.add_argument("--profiles", nargs="+", default=PROFILES, help='profiles; "a+b" composes two')
    ap.add_argument("--out", type=Path, default=ROOT / DEFAULT_OUT)
    ap.add_argument("--noise-box", type=float, default=None, metavar="B",
                    help="play the base with w = B tanh(N(0, I / B^2)) (DSRL's starting noise) instead of N(0, I)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    profiles = ["nominal"] + [p for p in args.profiles if p != "nominal"]
    seeds = list(parse_seeds(args.seeds) if args.seeds else suite_seeds("test", args.episodes))
    base = load_base_policy(args.base)
    checksum = base.checksum()
    policy = base if args.noise_box is None else BoxedNoise(base, args.noise_box)
    rel_base = os.path.relpath(args.base, ROOT) if Path(args.base).is_absolute() else str(args.base)

    done: dict[tuple[str, str], dict] = {}
    if args.out.is_file():
        old = json.loads(args.out.read_text())
        same = old.get("noise_box") == args.noise_box and old.get("seed_spec") == args.seeds
        same = same and old.get("seeds") == [seeds[0], seeds[-1]]
        if old.get("base_checksum") == checksum and same:
            done = {(r["task"], r["profile"]): r for r in old["rows"]}
    for task in args.tasks:
        for profile in profiles:
            row = done.get((task, profile))
            if row is None:
                row = evaluate_row(task, profile, policy, seeds, not args.no_progress)
                done[(task, profile)] = row
            print(f"{task:>10} {profile:<34} success={row['success_rate']:.3f}±{row['success_se']:.3f} "
                  f"collision={row['collision_rate']:.3f} timeout={row['timeout_rate']:.3f} "
                  f"nav={fmt(row['nav_time'], 2)} ({row['wall_s']} s)", flush=True)  # fmt: skip
            write(args, seeds, rel_base, checksum, list(done.values()))  # earlier runs' rows stay
    assert base.checksum() == checksum, "the base's weights changed during evaluation"
    print(f"wrote {args.out} and {args.out.with_suffix('.md')}")


def largest_loss(rows: list[dict]) -> dict | None:
    """The row with the largest significant success loss (or the largest loss, if none is significant)."""
    significant = [r for r in rows if r["vs_nominal"]["significant_loss"]]
    worst = min(significant or rows, key=lambda r: r["vs_nominal"]["delta_success"], default=None)
    return None if worst is None else {"task": worst["task"], "profile": worst["profile"], **worst["vs_nominal"]}


def write(args, seeds: list[int], base: str, checksum: str, rows: list[dict]) -> None:
    """The JSON and markdown for the rows so far (written after each row: a stopped run resumes),
    grouped by task in the order the tasks first appear."""
    tasks_first = list(dict.fromkeys(r["task"] for r in rows))
    rows = sorted(rows, key=lambda r: tasks_first.index(r["task"]))
    nominal = {r["task"]: r for r in rows if r["profile"] == "nominal"}
    for r in rows:
        r["changes_task"] = changes_task(r["profile"])
        r["vs_nominal"] = None if r["profile"] == "nominal" else versus_nominal(r, nominal[r["task"]])
    compared = [r for r in rows if r["vs_nominal"] is not None]
    worst = largest_loss(compared)
    pick = largest_loss([r for r in compared if not r["changes_task"]])
    profiles = " ".join(dict.fromkeys(r["profile"] for r in rows))
    tasks = " ".join(dict.fromkeys(r["task"] for r in rows))
    out = os.path.relpath(args.out.resolve(), ROOT)
    result = {
        "base": base, "base_checksum": checksum, "robot": "mecanum", "episodes": len(seeds),
        "noise_box": args.noise_box, "seed_spec": args.seeds,
        "seeds": [seeds[0], seeds[-1]],
        "command": "python experiments/base_dynamics_mismatch.py "
        + (f"--episodes {len(seeds)}" if args.seeds is None else f"--seeds {' '.join(args.seeds)}")
        + f" --tasks {tasks} --profiles {profiles}"
        + ("" if args.noise_box is None else f" --noise-box {args.noise_box:g}") + ("" if out == DEFAULT_OUT else f" --out {out}"),
        "significance": "loss when delta < -2 sqrt(p0(1-p0)/n + p1(1-p1)/n); paired: exact McNemar",
        "largest_loss": worst, "pick": pick,
        "rows": rows,
    }  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(markdown(result))


if __name__ == "__main__":
    main()
