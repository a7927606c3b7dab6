"""Evidence for the base policy (paper Sec. IV-B): the shipped base policy on the paper's evaluation tasks, and against its experts.

What it measures (all on the 500 fixed test seeds 1000..1499 unless --episodes says otherwise):
1. The unsteered base (w ~ N(0, I)) on Circle15 and Corridor5, holonomic and mecanum: success, collision,
   timeout, navigation time (successful episodes), return.
2. The three corridor conventions: the base run on Corridor5Area / Corridor5KeepLeft / Corridor5KeepRight
   (both robots), reporting violation_rate (violating steps / steps) and violating_episodes. The base's
   noise generator is re-seeded per episode from the episode's seed, so the base drives exactly the same
   episodes in Corridor5 and its three variants (only the convention bookkeeping differs), which the
   script checks (identical success/collision per seed).
3. Square30 (holonomic, where the experts were trained and the data collected): each expert's success
   (deterministic actions, as in collect) against the distilled base's. Target: within 5 points of the
   experts' mean.
Writes results/base/base_policy_eval.json and .md, and the metrics into the base's JSON sidecar.

    python experiments/base_policy_eval.py [--episodes 500] [--base PATH] [--experts P ...]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.eval import evaluate_on_seeds, suite_seeds  # noqa: E402
from socnav_mj.eval.rollout import episode_record  # noqa: E402
from socnav_mj.policies.base import DEFAULT_BASE, load_base_policy  # noqa: E402

KEYS = ("success_rate", "collision_rate", "timeout_rate", "nav_time", "return", "violation_rate",
        "violating_episodes", "episodes")  # fmt: skip
CONVENTIONS = {"area": "Corridor5Area", "keep_left": "Corridor5KeepLeft", "keep_right": "Corridor5KeepRight"}


class DeterministicExpert:
    name = "expert"

    def __init__(self, expert) -> None:
        self.expert = expert

    def reset(self) -> None:
        self.expert.reset()

    def act(self, obs):
        return self.expert.act(obs, deterministic=True)


def run(task: str, robot: str, policy, seeds, progress: bool, desc: str) -> tuple[dict, list[dict]]:
    """`socnav-mj evaluate`'s path (`evaluate_on_seeds`): the base's w ~ N(0, I) comes from a
    generator re-seeded from each episode's case seed, so the same case gives the same noise in
    every task variant, every run and every seed list."""
    t0 = time.perf_counter()
    summary, episodes = evaluate_on_seeds(task, policy, seeds, robot=robot, progress=progress, desc=desc)
    summary = {k: summary.get(k) for k in KEYS} | {"wall_s": round(time.perf_counter() - t0, 1)}
    return summary, [episode_record(e) for e in episodes]


def fmt(v) -> str:
    if v is None:
        return "-"
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, default=DEFAULT_BASE)
    ap.add_argument("--episodes", type=int, default=500, help="first N test seeds (500 = the suite)")
    ap.add_argument("--experts", nargs="*", default=None,
                    help="expert checkpoints (default: the ones the base's datasets came from)")
    ap.add_argument("--robots", nargs="+", default=["holonomic", "mecanum"])
    ap.add_argument("--skip-square", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "base" / "base_policy_eval.json")
    ap.add_argument("--no-sidecar", action="store_true", help="do not write metrics into <base>.json")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    progress = not args.no_progress
    seeds = list(suite_seeds("test", args.episodes))
    base = load_base_policy(args.base)
    checksum = base.checksum()
    result: dict = {
        "base": str(args.base), "base_checksum": checksum, "seeds": [seeds[0], seeds[-1]],
        "episodes": len(seeds), "noise": "w ~ N(0, I), generator re-seeded per episode from its case seed",
        "tasks": {}, "conventions": {}, "square30": {},
    }  # fmt: skip
    per_episode: dict[str, list[dict]] = {}

    for robot in args.robots:
        for task in ("Circle15", "Corridor5"):
            s, eps = run(task, robot, base, seeds, progress, f"{task}/{robot}")
            result["tasks"][f"{task}/{robot}"] = s
            per_episode[f"{task}/{robot}"] = eps
            print(f"{task:>10}/{robot:<9} " + "  ".join(f"{k}={fmt(s[k])}" for k in KEYS[:5]), flush=True)
        for conv, task in CONVENTIONS.items():
            s, eps = run(task, robot, base, seeds, progress, f"{task}/{robot}")
            ref = per_episode[f"Corridor5/{robot}"]
            same = all(a["success"] == b["success"] and a["steps"] == b["steps"] for a, b in zip(eps, ref, strict=True))
            s["same_episodes_as_corridor5"] = same
            result["conventions"][f"{conv}/{robot}"] = {"task": task, **s}
            print(f"{task:>18}/{robot:<9} violation_rate={fmt(s['violation_rate'])} "
                  f"violating_episodes={fmt(s['violating_episodes'])} same_episodes={same}", flush=True)

    if not args.skip_square:
        expert_paths = args.experts
        if expert_paths is None:
            expert_paths = [e["path"] for d in base.metadata.get("datasets", []) for e in d.get("experts", [])]
        from socnav_mj.pipeline.pretrain import load_expert

        experts = {}
        for p in expert_paths:
            s, _ = run("Square30", "holonomic", DeterministicExpert(load_expert(p)), seeds, progress, Path(p).name)
            experts[p] = s
            print(f"Square30 expert {p}: success={fmt(s['success_rate'])}", flush=True)
        sb, _ = run("Square30", "holonomic", base, seeds, progress, "Square30/base")
        mean_expert = float(np.mean([s["success_rate"] for s in experts.values()])) if experts else None
        gap = None if mean_expert is None else sb["success_rate"] - mean_expert
        result["square30"] = {
            "experts": experts, "base": sb, "experts_mean_success": mean_expert,
            "base_minus_experts_mean_points": None if gap is None else round(100 * gap, 1),
            "within_5_points": None if gap is None else bool(gap >= -0.05),
            "expert_actions": "act(obs, deterministic=True) (QSM: DDPM chain without exploration noise)",
        }  # fmt: skip
        print(f"Square30 base success={fmt(sb['success_rate'])} vs experts' mean {fmt(mean_expert)}", flush=True)

    assert base.checksum() == checksum, "the base's weights changed during evaluation"
    result["base_checksum_after"] = base.checksum()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    (args.out.with_suffix(".episodes.json")).write_text(json.dumps(per_episode) + "\n")
    args.out.with_suffix(".md").write_text(markdown(result))
    sidecar = Path(args.base).with_suffix(".json")
    if not args.no_sidecar and sidecar.is_file():
        info = json.loads(sidecar.read_text())
        if info.get("checksum") == checksum:
            info["metrics"] = {k: result[k] for k in ("episodes", "seeds", "tasks", "conventions", "square30")}
            info["metrics"]["source"] = "experiments/base_policy_eval.py"
            sidecar.write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    print(f"wrote {args.out}")


def markdown(r: dict) -> str:
    lines = [f"# Base policy evaluation ({r['episodes']} test seeds {r['seeds'][0]}..{r['seeds'][1]})", "",
             f"Base `{r['base']}` (checksum `{r['base_checksum'][:12]}`), {r['noise']}.", "",
             "| task / robot | success | collision | timeout | nav time (s) | return |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for name, s in r["tasks"].items():
        lines.append(f"| {name} | {fmt(s['success_rate'])} | {fmt(s['collision_rate'])} | "
                     f"{fmt(s['timeout_rate'])} | {fmt(s['nav_time'])} | {fmt(s['return'])} |")
    lines += ["", "| convention / robot | task | violation rate (steps) | violating episodes | success |",
              "|---|---|---|---|---|"]  # fmt: skip
    for name, s in r["conventions"].items():
        lines.append(f"| {name} | {s['task']} | {fmt(s['violation_rate'])} | "
                     f"{fmt(s['violating_episodes'])} | {fmt(s['success_rate'])} |")
    sq = r.get("square30") or {}
    if sq:
        lines += ["", "Square30 (holonomic): experts vs the distilled base", "",
                  "| policy | success | collision | timeout | nav time (s) |", "|---|---|---|---|---|"]
        for p, s in sq["experts"].items():
            lines.append(f"| expert `{p}` | {fmt(s['success_rate'])} | {fmt(s['collision_rate'])} | "
                         f"{fmt(s['timeout_rate'])} | {fmt(s['nav_time'])} |")
        b = sq["base"]
        lines.append(f"| **base** | {fmt(b['success_rate'])} | {fmt(b['collision_rate'])} | "
                     f"{fmt(b['timeout_rate'])} | {fmt(b['nav_time'])} |")
        lines += ["", f"Base minus experts' mean success: {sq['base_minus_experts_mean_points']} points "
                      f"(target: within 5; met: {sq['within_5_points']})."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
