"""Does the RL objective itself prefer the adapted behaviour? Discounted terminal value, base vs adapted.

    python experiments/dsrl_objective_check.py --runs runs/dsrl_qsm_nb1/Circle15 --final 100 \
        --gammas 0.974 0.99 1.0 --out results/dsrl/objective_check_circle15.md

DSRL maximises the *discounted* return of eq. (1). In Circle15 the only large rewards are terminal: +1 on
reaching the goal after n steps, -0.25 on a collision after n steps. Their value from the start state is
V = success * gamma^(n-1) - 0.25 * collision * gamma^(n-1). With gamma = 0.974 (0.9 per second, CrowdNav),
arriving 3 s sooner is worth more than a ~10 % collision rate costs, so a learner that is doing its job
can trade success for speed; with gamma -> 1 it cannot. This script computes V per episode from the logged
outcomes and step counts, with the run's own reward constants (config.json), for the adapted policy's final
`--final` episodes of each seed and for the base's paired episodes (same env seeds). The discomfort term
(d - 0.2) * 0.125 for clearances under 0.2 m is left out of V; the run's logged `discounted_return`, which has
it at the run's gamma, is shown as well, and so is the undiscounted discomfort per episode (the return less
its terminal part). If V(adapted) > V(base) at the run's gamma while the success rate falls, the success loss
is what the objective asks for, not a learning failure.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from socnav_mj.eval.protocol import Log, read_log, seed_dirs
from socnav_mj.rewards import RewardConfig


def terminal_reward(log: Log, reward: RewardConfig) -> np.ndarray:
    """Per episode, the terminal part of eq. (1): the success reward or the collision penalty (or 0)."""
    return reward.success_reward * log["success"] + reward.collision_penalty * log["collision"]


def terminal_value(log: Log, terminal: np.ndarray, gamma: float) -> float:
    """Mean over episodes of the discounted terminal reward, seen from the start state."""
    return float(np.mean(terminal * gamma ** (log["steps"] - 1)))


def seed_table(seed_dir: Path, final: int, gammas: list[float]) -> dict:
    config = json.loads((seed_dir / "config.json").read_text())
    reward = RewardConfig(**config["task_config"]["reward"])  # the run's own eq. (1) constants
    adapted = {k: v[-final:] for k, v in read_log(seed_dir / "episodes.csv").items()}
    base = read_log(seed_dir / "base_episodes.csv")
    paired = np.isin(base["env_seed"], adapted["env_seed"])  # the base's episodes on the same env seeds
    base = {k: v[paired] for k, v in base.items()}
    row = {"seed": seed_dir.name, "run_gamma": config["method_config"]["gamma"], "episodes": len(adapted["steps"])}
    for name, log in (("base", base), ("adapted", adapted)):
        success = log["success"] > 0
        row[f"{name}_success"] = float(np.mean(log["success"]))
        row[f"{name}_nav_time"] = float(np.mean(log["nav_time"][success]))
        row[f"{name}_logged_discounted"] = float(np.mean(log["discounted_return"]))
        # undiscounted discomfort: the return less its terminal part (the (d - 0.2) * 0.125 steps)
        terminal = terminal_reward(log, reward)
        row[f"{name}_discomfort"] = float(np.mean(log["return"] - terminal))
        for g in gammas:
            row[f"{name}_V@{g}"] = terminal_value(log, terminal, g)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, nargs="+", required=True, help="task dirs holding seed_*/")
    parser.add_argument("--final", type=int, default=100, help="adapted episodes at the end of each seed")
    parser.add_argument("--gammas", type=float, nargs="+", default=[0.974, 0.99, 1.0])
    parser.add_argument("--out", type=Path, required=True, help="markdown file (a .json is written beside it)")
    args = parser.parse_args()
    rows = []
    for task_dir in args.runs:
        for seed_dir in seed_dirs(task_dir):
            if (seed_dir / "base_episodes.csv").is_file():
                rows.append({"run": str(task_dir), **seed_table(seed_dir, args.final, args.gammas)})
    if not rows:
        raise SystemExit(f"no seed_*/episodes.csv with base_episodes.csv under {args.runs}")
    head = ["run", "seed", "run gamma", "success base -> adapted", "nav time base -> adapted [s]",
            "logged disc. return base -> adapted", "discomfort per episode base -> adapted"]
    head += [f"V at gamma={g}: base -> adapted" for g in args.gammas]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["run"], r["seed"], str(r["run_gamma"]),
                 f"{r['base_success']:.3f} -> {r['adapted_success']:.3f}",
                 f"{r['base_nav_time']:.2f} -> {r['adapted_nav_time']:.2f}",
                 f"{r['base_logged_discounted']:.3f} -> {r['adapted_logged_discounted']:.3f}",
                 f"{r['base_discomfort']:.3f} -> {r['adapted_discomfort']:.3f}"]
        cells += [f"{r[f'base_V@{g}']:.3f} -> {r[f'adapted_V@{g}']:.3f}" for g in args.gammas]
        lines.append("| " + " | ".join(cells) + " |")
    text = (f"# Discounted terminal value of eq. (1), base vs the adapted policy's final {args.final} episodes\n\n"
            f"`python experiments/dsrl_objective_check.py --runs {' '.join(map(str, args.runs))} "
            f"--final {args.final} --gammas {' '.join(map(str, args.gammas))} --out {args.out}`\n\n"
            + "\n".join(lines) + "\n")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    args.out.with_suffix(".json").write_text(json.dumps(rows, indent=2) + "\n")
    print(text)


if __name__ == "__main__":
    main()
