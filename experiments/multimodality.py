"""Is the base multimodal where it matters? Pass-left / pass-right modes in front of an oncoming pedestrian.

DSRL can only steer the base towards behaviours the base can produce, so in Corridor5 the base must hold
both ways past an oncoming pedestrian. Protocol:
- states: roll the unsteered base (episode-seeded noise, as base_policy_eval.py) in Corridor5 on the test
  seeds; the first step of each episode where a pedestrian is *oncoming ahead* is kept (relative
  positions in world axes, corridor along +y): 0.8 m <= y_rel <= 3.5 m, |x_rel| <= 0.6 m, relative velocity y < -0.8 m/s (walking towards the robot),
  goal still ahead (gy > 1.5 m); with `--max-lateral-speed V`, the first such step at which the robot also
  moves sideways (world x) slower than V m/s, i.e. has not yet committed to a side (the plain selection's
  states mostly have: the side is picked in the first steps, while the pedestrians still stand);
- at each state decode 256 noises w ~ N(0, I) (one fixed draw, shared by all states) with DDIM-5;
- lateral component: the action (a velocity command in the robot frame, whose x axis points along the
  corridor since the robot starts with yaw pi/2) rotated into world axes; its world x component is the
  lateral one, and seen from above -x is left, +x is right: "left" a_x < -0.1, "right" a_x > +0.1;
- a state has **two modes** when both sides hold >= 10 % of the noises *and* the actions leave a gap
  between the sides: the density of a_x in the middle band |a_x| <= 0.1 (neither left nor right) is at
  most half the density of the densest 0.2-wide window on the *less* crowded side (`gap_ratio` <= 0.5).
  A single hump over both sides (Gaussian, or flat like a uniform) has its middle as dense as its sides
  and fails; two groups of pass-left and pass-right actions with few in between pass. Windows use the
  middle band's width, so both densities are measured at one resolution; a window may reach past -1/+1,
  so actions saturated at a full sidestep count as a mode.
  (Ashman's D of a 2-means split is not used: a hard split passes D > 2 for almost any sample -- a
  single Gaussian gives D ~ 2.7, a uniform ~ 3.4.)
Writes results/base/multimodality.json and multimodality.png (scene, action scatter, and the noise plane
coloured by the side each noise leads to: the partition DSRL's noise policy chooses from).

    python experiments/multimodality.py [--base PATH] [--states 24] [--robot holonomic] [--max-lateral-speed V]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.algos.replay import obs_to_torch  # noqa: E402
from socnav_mj.eval import suite_seeds  # noqa: E402
from socnav_mj.policies.base import DEFAULT_BASE, BasePolicy, load_base_policy  # noqa: E402

N_NOISE, SIDE_MARGIN, MIN_SHARE, MAX_GAP_RATIO = 256, 0.1, 0.10, 0.5


def to_world(xy: np.ndarray, yaw: float) -> np.ndarray:
    """Robot-frame vectors (..., 2) -> world-aligned ones (the obs frame is rotated by the robot's yaw)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], axis=-1)


def world_obs(obs: dict[str, np.ndarray], yaw: float) -> dict[str, np.ndarray]:
    """Goal and pedestrians relative to the robot in world-aligned axes (corridor along +y)."""
    peds = obs["pedestrians"]
    return {"goal": to_world(obs["robot"][:2], yaw),
            "pedestrians": np.concatenate([to_world(peds[:, :2], yaw), to_world(peds[:, 2:], yaw)], axis=1),
            "mask": obs["mask"]}  # fmt: skip


def oncoming(obs: dict[str, np.ndarray], yaw: float) -> int | None:
    """Index of the nearest oncoming pedestrian ahead, or None (world-aligned relative axes)."""
    w = world_obs(obs, yaw)
    if w["goal"][1] <= 1.5:
        return None
    best, best_y = None, np.inf
    for i, (px, py, _vx, vy) in enumerate(w["pedestrians"]):
        if w["mask"][i] > 0.5 and 0.8 <= py <= 3.5 and abs(px) <= 0.6 and vy < -0.8 and py < best_y:
            best, best_y = i, py
    return best


def find_states(base: BasePolicy, task: str, robot: str, want: int, max_episodes: int,
                max_lateral_speed: float | None = None) -> list[dict]:
    """First oncoming state of each episode (optionally: first one with the robot not sidestepping)."""
    from socnav_mj.gym import SocNavEnv

    env = SocNavEnv(task=task, robot=robot)
    states = []
    for seed in suite_seeds("test", max_episodes):
        obs, _ = env.reset(seed=seed)
        base.generator.manual_seed(10_000_019 * 7 + seed)
        done, step = False, 0
        while not done:
            yaw = float(env.task.robot_state.yaw)
            i = oncoming(obs, yaw)
            lateral = abs(float(to_world(obs["robot"][3:5], yaw)[0]))  # robot's world-x (sideways) speed
            if i is not None and (max_lateral_speed is None or lateral < max_lateral_speed):
                states.append({"seed": seed, "step": step, "ped": i, "yaw": yaw,
                               "obs": {k: v.copy() for k, v in obs.items()}})  # fmt: skip
                break
            obs, _, term, trunc, _ = env.step(base.act(obs))
            done, step = term or trunc, step + 1
        if len(states) >= want:
            break
    env.close()
    return states


def decode_noises(base: BasePolicy, obs: dict[str, np.ndarray], noise: torch.Tensor) -> np.ndarray:
    """The base's action at one state for every row of `noise` (M, 2): one batched DDIM decode."""
    obs_t, _ = obs_to_torch({k: np.repeat(v[None], len(noise), 0) for k, v in obs.items()})
    return base.act_torch(obs_t, noise).numpy()


def side_gap(x: np.ndarray) -> tuple[float, float, float]:
    """(left peak density, right peak density, middle density / lower peak) of a 1-D sample.

    Densities are shares per unit of a_x: the middle band |x| <= SIDE_MARGIN, and on each side the densest
    window of the band's width (centres 0.01 apart, windows wholly on that side). The ratio is inf when a
    side is empty.
    """
    x = np.sort(np.asarray(x, np.float64))
    width = 2 * SIDE_MARGIN
    n = len(x)

    def count(lo: float, hi: float) -> int:
        return int(np.searchsorted(x, hi, "right") - np.searchsorted(x, lo, "left"))

    middle = count(-SIDE_MARGIN, SIDE_MARGIN) / n / width
    left = max(count(c - SIDE_MARGIN, c + SIDE_MARGIN) for c in np.arange(-1.1, -width + 1e-9, 0.01))
    right = max(count(c - SIDE_MARGIN, c + SIDE_MARGIN) for c in np.arange(width, 1.1 + 1e-9, 0.01))
    peak_l, peak_r = left / n / width, right / n / width
    lower = min(peak_l, peak_r)
    return peak_l, peak_r, (middle / lower if lower > 0 else float("inf"))


def mode_stats(actions: np.ndarray, yaw: float) -> dict:
    """Side shares and the middle gap of the world-lateral component of the commanded velocity."""
    ax = to_world(actions.astype(np.float64), yaw)[:, 0]
    left, right = float((ax < -SIDE_MARGIN).mean()), float((ax > SIDE_MARGIN).mean())
    peak_left, peak_right, gap = side_gap(ax)
    return {
        "left_share": left, "right_share": right, "middle_share": 1.0 - left - right,
        "peak_density_left": peak_left, "peak_density_right": peak_right,
        "gap_ratio": gap if np.isfinite(gap) else None,
        "two_modes": bool(min(left, right) >= MIN_SHARE and gap <= MAX_GAP_RATIO),
        "mean_action": [float(v) for v in actions.mean(0)], "std_action": [float(v) for v in actions.std(0)],
    }  # fmt: skip


def plot(states: list[dict], noise: np.ndarray, path: Path, title: str, max_cols: int = 6) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    picked = sorted(states, key=lambda s: -min(s["stats"]["left_share"], s["stats"]["right_share"]))
    picked = picked[:max_cols]
    cols = len(picked)
    fig, axes = plt.subplots(3, cols, figsize=(2.8 * cols, 8.4), squeeze=False)
    for j, st in enumerate(picked):
        obs, acts = world_obs(st["obs"], st["yaw"]), to_world(st["actions"], st["yaw"])
        side = np.where(acts[:, 0] < -SIDE_MARGIN, 0, np.where(acts[:, 0] > SIDE_MARGIN, 2, 1))
        colours = np.array(["tab:blue", "0.6", "tab:red"])[side]
        ax = axes[0, j]
        ax.add_patch(plt.Circle((0, 0), 0.3, color="k"))
        for i, (px, py, vx, vy) in enumerate(obs["pedestrians"]):
            if obs["mask"][i] > 0.5:
                ax.add_patch(plt.Circle((px, py), 0.3, color="tab:orange" if i == st["ped"] else "0.5"))
                ax.arrow(px, py, 0.5 * vx, 0.5 * vy, head_width=0.12, color="0.3")
        gx, gy = obs["goal"]
        ax.plot([0, gx], [0, gy], "g--", lw=0.8)
        ax.set(xlim=(-3, 3), ylim=(-1.5, 4.5), aspect="equal", title=f"seed {st['seed']} step {st['step']}")
        ax.tick_params(labelsize=6)
        ax = axes[1, j]
        ax.scatter(acts[:, 0], acts[:, 1], s=5, c=colours)
        ax.axvline(0, color="k", lw=0.5)
        s = st["stats"]
        ax.set(xlim=(-1.05, 1.05), ylim=(-1.05, 1.05), aspect="equal",
               title=f"L {s['left_share']:.2f} R {s['right_share']:.2f} gap {s['gap_ratio'] if s['gap_ratio'] is not None else float('inf'):.2f}")  # fmt: skip
        ax.tick_params(labelsize=6)
        ax = axes[2, j]
        ax.scatter(noise[:, 0], noise[:, 1], s=5, c=colours)
        ax.set(xlim=(-3.2, 3.2), ylim=(-3.2, 3.2), aspect="equal")
        ax.tick_params(labelsize=6)
    axes[0, 0].set_ylabel("scene around the robot (m, world axes)\norange: oncoming ped")
    axes[1, 0].set_ylabel("actions from 256 noises\n(world v_x, v_y); blue left, red right")
    axes[2, 0].set_ylabel("noise w coloured by side")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, default=DEFAULT_BASE)
    ap.add_argument("--task", default="Corridor5")
    ap.add_argument("--robot", default="holonomic")
    ap.add_argument("--states", type=int, default=24)
    ap.add_argument("--max-episodes", type=int, default=500)
    ap.add_argument("--max-lateral-speed", type=float, default=None, metavar="V",
                    help="keep only states where the robot moves sideways slower than V m/s (not yet committed)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "base" / "multimodality.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    base = load_base_policy(args.base)
    states = find_states(base, args.task, args.robot, args.states, args.max_episodes, args.max_lateral_speed)
    if not states:
        raise SystemExit("no state with an oncoming pedestrian ahead was found")
    noise = torch.randn(N_NOISE, 2, generator=torch.Generator().manual_seed(0))
    for st in states:
        st["actions"] = decode_noises(base, st["obs"], noise)
        st["stats"] = mode_stats(st["actions"], st["yaw"])
    two = [s for s in states if s["stats"]["two_modes"]]
    result = {
        "base": str(args.base), "base_checksum": base.checksum(), "task": args.task, "robot": args.robot,
        "noises_per_state": N_NOISE, "noise": "one fixed draw N(0, I), generator seed 0",
        "max_lateral_speed": args.max_lateral_speed,
        "criterion": f"left a_x<-{SIDE_MARGIN}, right a_x>{SIDE_MARGIN}; two modes if both >= "
                     f"{MIN_SHARE:.0%} and the density of |a_x|<={SIDE_MARGIN} <= {MAX_GAP_RATIO} x the densest "
                     f"{2 * SIDE_MARGIN}-wide window of the less crowded side",
        "states": len(states), "states_with_two_modes": len(two),
        "share_two_modes": len(two) / len(states),
        "median_minority_share": float(np.median([min(s["stats"]["left_share"], s["stats"]["right_share"])
                                                  for s in states])),
        "per_state": [{"seed": s["seed"], "step": s["step"], "oncoming_ped": s["ped"],
                       "ped_rel_world": [float(v) for v in
                                         world_obs(s["obs"], s["yaw"])["pedestrians"][s["ped"]]],
                       **s["stats"]} for s in states],
    }  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    undecided = "" if args.max_lateral_speed is None else f" (robot sideways < {args.max_lateral_speed} m/s)"
    title = (f"{args.task}/{args.robot}: {len(two)}/{len(states)} oncoming-pedestrian states{undecided} with two "
             f"modes (pass left / pass right), 256 noises each")
    plot(states, noise.numpy(), args.out.with_suffix(".png"), title)
    print(json.dumps({k: result[k] for k in ("states", "states_with_two_modes", "share_two_modes",
                                              "median_minority_share")}))  # fmt: skip
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
