"""Does the distilled base keep its experts' two ways past a pedestrian, where its data came from?

The Corridor5 probe (multimodality_probe.py) finds QSM experts with two clean modes in front of
oncoming pedestrians and the bases distilled from them with at most one mode and a thin spread of
minority actions. Corridor5 is not where the data came from, so two causes remain: the DDPM fails to fit
the experts' conditional distributions (underfitting: a fix in distillation), or it fits them on
Square30 states and does not carry them to Corridor5 (generalisation). This script asks on Square30
states taken from the very datasets the base was distilled from:

- states: rows of the collect datasets (`--data`, successful Square30 episodes of all experts) with an
  oncoming pedestrian ahead *in the goal frame* (x along the direction to the goal): 0.8 <= x <= 3.5 m,
  |y| <= 0.6 m, relative velocity along x < -0.8 m/s, goal > 1.5 m away; `--states` rows drawn
  uniformly (seeded) from all such rows;
- at each state: every QSM expert draws 256 samples of its DDPM chain (`act(obs, deterministic=True)`,
  exactly how collect produced the data), pooled with equal weights (768 actions: the data's conditional
  up to the experts' visiting frequencies); the base decodes the fixed 256 noises w ~ N(0, I);
- lateral = the action's component across the goal direction (+ left); the same side margin, shares and
  middle-gap criterion as multimodality.py;
- `--samplers` decodes the same network with other DDIM grids (`DiffusionPolicy.with_sampler`, weights
  shared): "leading:5" is the shipped sampler (the paper's DDIM-5 on DPPO's grid), "trailing:5" starts
  the 5 steps at t = 99, where w ~ N(0, I) belongs, and "leading:100" is the full 100-step chain. What
  changes between them is the sampler's error, not the training's.

    python experiments/distill_multimodality.py --base assets/policies/base_qsm_multiseed.pt \
        --data runs/base_qsm_v3/data/qsm_s{0,1,2}.npz --experts assets/policies/experts/qsm_s{0,1,2}.pt \
        --out results/base/qsm_multiseed_square30_modes.json
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "experiments"))

from multimodality import N_NOISE, mode_stats  # noqa: E402
from multimodality_probe import Decoder  # noqa: E402

from socnav_mj.algos.replay import obs_to_torch  # noqa: E402
from socnav_mj.pipeline.collect import load_dataset  # noqa: E402
from socnav_mj.policies.base import load_base_policy  # noqa: E402

LATERAL_YAW = np.pi / 2  # mode_stats rotates by a yaw; pi/2 maps goal-frame left (+y) to its "left"


def rotate(xy: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate vectors (..., 2) by -angle (...,): robot frame -> goal frame when angle is the goal heading."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * xy[..., 0] + s * xy[..., 1], -s * xy[..., 0] + c * xy[..., 1]], axis=-1)


def oncoming_rows(obs: dict[str, np.ndarray]) -> np.ndarray:
    """Indices of dataset rows with an oncoming pedestrian ahead in the goal frame."""
    heading = obs["robot"][:, 2]  # atan2(gy, gx) in the robot frame
    pos = rotate(obs["pedestrians"][..., :2], heading[:, None])  # (S, N, 2)
    vel = rotate(obs["pedestrians"][..., 2:], heading[:, None])
    ahead = ((pos[..., 0] >= 0.8) & (pos[..., 0] <= 3.5) & (np.abs(pos[..., 1]) <= 0.6)
             & (vel[..., 0] < -0.8) & (obs["mask"] > 0.5))  # fmt: skip
    far = np.hypot(obs["robot"][:, 0], obs["robot"][:, 1]) > 1.5
    return np.flatnonzero(ahead.any(1) & far)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, required=True)
    ap.add_argument("--data", type=Path, nargs="+", required=True)
    ap.add_argument("--experts", type=Path, nargs="+", required=True)
    ap.add_argument("--states", type=int, default=48)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--samplers", nargs="+", default=["leading:5", "trailing:5", "leading:20", "leading:100"],
                    help="DDIM grids to decode the base with, SPACING:STEPS; the first is the headline")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    base = load_base_policy(args.base)
    noise = torch.randn(N_NOISE, 2, generator=torch.Generator().manual_seed(0))
    samplers = {}
    for spec in args.samplers:
        spacing, _, steps = spec.partition(":")
        samplers[spec] = base.policy.with_sampler(int(steps), spacing)
    # the probe's decoder: 256 DDPM-chain samples per state, chain seeded 7_000_001 + 97·state + expert
    experts = [Decoder(p.stem, p, noise, is_base=False, seed_offset=7_000_001) for p in args.experts]
    if any(e.policy.algo != "qsm" for e in experts):
        raise SystemExit("--experts must be QSM experts (a SAC expert acts deterministically: no distribution)")
    pools = []
    for path in args.data:
        obs = load_dataset(path).obs()
        rows = oncoming_rows(obs)
        pools.append((path, obs, rows))
    total = sum(len(r) for _, _, r in pools)
    if total == 0:
        raise SystemExit("no dataset row has an oncoming pedestrian ahead")
    rng = np.random.default_rng(args.seed)
    picks = np.sort(rng.choice(total, size=min(args.states, total), replace=False))
    offsets = np.cumsum([0] + [len(r) for _, _, r in pools])
    per_state = []
    for i, p in enumerate(picks):
        d = int(np.searchsorted(offsets, p, "right") - 1)
        path, obs, rows = pools[d]
        row = int(rows[p - offsets[d]])
        state = {k: v[row] for k, v in obs.items()}
        heading = float(state["robot"][2])
        batch = {k: np.repeat(v[None], N_NOISE, 0) for k, v in state.items()}
        obs_t, _ = obs_to_torch(batch)
        base_a = {k: rotate(dp.sample(obs_t, noise=noise).numpy().astype(np.float64), heading)
                  for k, dp in samplers.items()}
        expert_a = [rotate(e.actions(state, 97 * i + j), heading) for j, e in enumerate(experts)]
        pooled = np.concatenate(expert_a)
        per_state.append({
            "dataset": str(path), "row": row,
            "base": {k: mode_stats(a, LATERAL_YAW) for k, a in base_a.items()},
            "experts_pooled": mode_stats(pooled, LATERAL_YAW),
            "experts": [mode_stats(a, LATERAL_YAW) for a in expert_a],
        })  # fmt: skip

    def summary(key: str, idx: int | str | None = None) -> dict:
        stats = [s[key] if idx is None else s[key][idx] for s in per_state]
        return {"two_mode_states": int(sum(s["two_modes"] for s in stats)),
                "mean_minority_share": float(np.mean([min(s["left_share"], s["right_share"]) for s in stats])),
                "mean_middle_share": float(np.mean([s["middle_share"] for s in stats])),
                "states_with_both_sides_10pct": int(sum(min(s["left_share"], s["right_share"]) >= 0.1
                                                        for s in stats))}  # fmt: skip

    def agreement(spec: str) -> dict:
        """How well the base's side shares follow the pooled experts' (sampler `spec`)."""
        b = [s["base"][spec] for s in per_state]
        e = [s["experts_pooled"] for s in per_state]
        b_min = np.array([min(x["left_share"], x["right_share"]) for x in b])
        e_min = np.array([min(x["left_share"], x["right_share"]) for x in e])
        same = np.mean([(x["left_share"] > x["right_share"]) == (y["left_share"] > y["right_share"])
                        for x, y in zip(b, e, strict=True)])  # fmt: skip
        return {"minority_share_correlation": float(np.corrcoef(b_min, e_min)[0, 1]),
                "same_majority_side": float(same)}  # fmt: skip

    result = {
        "command": "python experiments/distill_multimodality.py " + shlex.join(sys.argv[1:]),
        "base": str(args.base), "base_checksum": base.checksum(), "experts": [str(p) for p in args.experts],
        "datasets": [str(p) for p in args.data], "candidate_rows": int(total), "states": len(per_state),
        "base_summary": {k: summary("base", k) | agreement(k) for k in samplers},
        "experts_pooled_summary": summary("experts_pooled"),
        "each_expert_summary": [summary("experts", j) for j in range(len(experts))],
        "per_state": per_state,
    }  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    keys = ("candidate_rows", "states", "base_summary", "experts_pooled_summary", "each_expert_summary")
    print(json.dumps({k: result[k] for k in keys}, indent=1))


if __name__ == "__main__":
    main()
