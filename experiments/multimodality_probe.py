"""Why is the base unimodal in front of most oncoming pedestrians? Its data's experts, probed directly.

`multimodality.py` finds the shipped QSM base two-moded (pass left *and* pass right) in only 2 of 24
Corridor5 states with an oncoming pedestrian. Two causes are possible and call for different fixes:
(a) distillation collapses modes that the experts' data holds, or (b) the data has one mode there,
because the geometry decides the side (the pedestrian is already drifting one way) or because every
expert passes on the same side (a shared convention). This probe separates them, for every base and
for the experts the bases were distilled from:

1. **Head-on probe** (symmetric by construction): the robot drives along its x axis towards a goal
   6 m ahead at speed v_r, and one pedestrian walks straight at it on the same line (lateral offset 0,
   speed 1 m/s, relative velocity -(1 + v_r)), at distances d in {1.5, 2, 2.5, 3, 4} m, v_r in
   {0.5, 1.0}. Nothing in the state favours a side, so a policy holding both ways past shows two modes;
   one that always passes left has learnt a convention. Pedestrians of the other slots are masked out.
2. **Real states made head-on**: the real oncoming states of item 3, with the robot's lateral velocity
   set to 0 (every pedestrian's relative velocity corrected to match) and the oncoming pedestrian moved
   onto the robot's line of travel (lateral offset 0, lateral velocity 0). The rest of the crowd and the
   goal stay as they were, so the state is a Corridor5 state in which the robot has not yet committed to
   a side; the other pedestrians may still make one side better.
3. **Mirror test** on the real oncoming states of `multimodality.py` (the same selection, found by
   rolling the multi-seed QSM base on the Corridor5 test seeds): each state s and its mirror image M(s)
   (robot-frame y -> -y for the goal, heading, velocities and pedestrians) are decoded; a policy whose
   side follows the geometry passes on opposite sides in s and M(s); "same side in both" means the side
   comes from the policy's preference, not from the scene.

Actions are velocity commands in the robot frame: lateral a_y > 0.1 is left, < -0.1 right (the same
margin, shares and middle-gap criterion as multimodality.py). Bases decode the fixed draw of 256 noises
w ~ N(0, I) (generator seed 0); a QSM expert draws 256 samples of its DDPM chain at the state with
`act(obs, deterministic=True)`, which is exactly how `socnav-mj collect` produced the data (exploration
noise off, chain stochastic; the expert's generator seeded per state for reproducibility). SAC experts
act deterministically, so each has one action per state: its side only.

    python experiments/multimodality_probe.py --out results/base/multimodality_probe.json
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shlex
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "experiments"))

from multimodality import N_NOISE, SIDE_MARGIN, decode_noises, find_states, mode_stats  # noqa: E402
from multimodality import plot as plot_states  # noqa: E402

from socnav_mj.pipeline.pretrain import load_expert  # noqa: E402
from socnav_mj.policies.base import load_base_policy  # noqa: E402
from socnav_mj.suite import mirror_observation as mirror  # noqa: E402  (left <-> right)

POLICIES = ROOT / "assets" / "policies"
BASES = {
    "multi-seed QSM base": POLICIES / "base_qsm_multiseed.pt",
    "single-seed QSM base s0": POLICIES / "base_qsm_single.pt",
    "single-seed QSM base s1": POLICIES / "base_qsm_single_s1.pt",
    "single-seed QSM base s2": POLICIES / "base_qsm_single_s2.pt",
    "multi-seed SAC base": POLICIES / "base_sac_multiseed.pt",
    "multi-seed QSM base, mirrored data": POLICIES / "base_qsm_multiseed_mirror.pt",
}
EXPERTS = {f"{algo.upper()} expert s{s}": POLICIES / "experts" / f"{algo}_s{s}.pt"
           for algo in ("qsm", "sac") for s in range(3)}  # fmt: skip
DISTANCES, ROBOT_SPEEDS, PED_SPEED, GOAL_AHEAD = (1.5, 2.0, 2.5, 3.0, 4.0), (0.5, 1.0), 1.0, 6.0
ROBOT_FRAME_YAW = math.pi / 2  # mode_stats rotates by the yaw; pi/2 maps robot-left (+y) to world -x ("left")


def head_on_state(d: float, v_r: float, offset: float = 0.0) -> dict[str, np.ndarray]:
    """Robot-frame observation: goal GOAL_AHEAD ahead, one pedestrian at (d, offset) walking at the robot."""
    robot = np.array([GOAL_AHEAD, 0.0, 0.0, v_r, 0.0], np.float32)
    peds = np.array([[d, offset, -(PED_SPEED + v_r), 0.0]], np.float32)
    return {"robot": robot, "pedestrians": peds, "mask": np.ones(1, np.float32)}


def made_head_on(obs: dict[str, np.ndarray], ped: int) -> dict[str, np.ndarray]:
    """A real robot-frame state with the robot not yet sidestepping and pedestrian `ped` dead ahead."""
    robot, peds = obs["robot"].copy(), obs["pedestrians"].copy()
    peds[:, 3] += robot[4]  # relative velocities for a robot whose lateral velocity is 0
    robot[4] = 0.0
    peds[ped, 1] = 0.0  # on the robot's line of travel
    peds[ped, 3] = 0.0  # walking straight at it
    return {"robot": robot, "pedestrians": peds, "mask": obs["mask"].copy()}


class Decoder:
    """256 actions at one state: the fixed noise draw for a base, 256 chain samples for an expert."""

    def __init__(self, name: str, path: Path, noise: torch.Tensor, is_base: bool,
                 seed_offset: int = 1_000_003) -> None:
        self.name, self.path, self.noise, self.is_base = name, path, noise, is_base
        self.policy = load_base_policy(path) if self.is_base else load_expert(path)
        self.samples = N_NOISE if (self.is_base or self.policy.algo == "qsm") else 1
        self.seed_offset = seed_offset  # a QSM expert's chain is seeded seed_offset + state_index

    def actions(self, obs: dict[str, np.ndarray], state_index: int) -> np.ndarray:
        if self.is_base:
            return decode_noises(self.policy, obs, self.noise)
        if self.policy.algo == "qsm":
            self.policy.agent.generator.manual_seed(self.seed_offset + state_index)
        batch = {k: np.repeat(v[None], self.samples, 0) for k, v in obs.items()}
        return np.asarray(self.policy.act(batch, deterministic=True), np.float64)


def side(stats: dict) -> str:
    """Majority side of a state's decoded actions: 'L', 'R' or 'M' (straight on / slowing)."""
    shares = {"L": stats["left_share"], "R": stats["right_share"], "M": stats["middle_share"]}
    return max(shares, key=shares.get)


def compact(stats: dict) -> dict:
    return {k: round(stats[k], 4) if isinstance(stats[k], float) else stats[k]
            for k in ("left_share", "right_share", "middle_share", "gap_ratio", "two_modes")}  # fmt: skip


def probe(decoders: list[Decoder], real_states: list[dict]) -> dict:
    head_on = [(d, v) for v in ROBOT_SPEEDS for d in DISTANCES]
    out: dict = {}
    for dec in decoders:
        rows = []
        for i, (d, v) in enumerate(head_on):
            st = mode_stats(dec.actions(head_on_state(d, v), i), ROBOT_FRAME_YAW)
            rows.append({"distance": d, "robot_speed": v, **compact(st)})
        made = []
        for i, st in enumerate(real_states):
            a = mode_stats(dec.actions(made_head_on(st["obs"], st["ped"]), 200 + i), ROBOT_FRAME_YAW)
            made.append({"seed": st["seed"], "step": st["step"], **compact(a)})
        mirrored = []
        for i, st in enumerate(real_states):
            obs = st["obs"]
            a, b = (mode_stats(dec.actions(o, 100 + 2 * i + j), ROBOT_FRAME_YAW)
                    for j, o in enumerate((obs, mirror(obs))))  # fmt: skip
            mirrored.append({"seed": st["seed"], "step": st["step"], "side": side(a), "mirror_side": side(b),
                             "two_modes": a["two_modes"], "mirror_two_modes": b["two_modes"]})  # fmt: skip
        flips = sum(m["side"] != m["mirror_side"] and "M" not in (m["side"], m["mirror_side"])
                    for m in mirrored)  # fmt: skip
        sides_all = [m["side"] for m in mirrored] + [m["mirror_side"] for m in mirrored]
        out[dec.name] = {
            "path": str(dec.path.relative_to(ROOT) if dec.path.is_relative_to(ROOT) else dec.path), "samples_per_state": dec.samples,
            "head_on": rows,
            "head_on_two_modes": sum(r["two_modes"] for r in rows), "head_on_states": len(rows),
            "head_on_mean_left_share": float(np.mean([r["left_share"] for r in rows])),
            "head_on_mean_right_share": float(np.mean([r["right_share"] for r in rows])),
            "made_head_on": made, "made_head_on_two_modes": sum(r["two_modes"] for r in made),
            "made_head_on_mean_left_share": float(np.mean([r["left_share"] for r in made])),
            "made_head_on_mean_right_share": float(np.mean([r["right_share"] for r in made])),
            "mirror": mirrored, "mirror_states": len(mirrored), "mirror_flips": int(flips),
            "real_and_mirrored_left_majority": sides_all.count("L") / len(sides_all),
            "real_and_mirrored_two_modes": sum(m["two_modes"] + m["mirror_two_modes"] for m in mirrored),
        }  # fmt: skip
    return out


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result)
    fig, axes = plt.subplots(1, 2, figsize=(12, 0.45 * len(names) + 1.8), sharey=True)
    y = np.arange(len(names))[::-1]
    left = [result[n]["head_on_mean_left_share"] for n in names]
    right = [result[n]["head_on_mean_right_share"] for n in names]
    axes[0].barh(y, left, color="tab:blue", label="pass left")
    axes[0].barh(y, right, left=left, color="tab:red", label="pass right")
    axes[0].barh(y, 1 - np.array(left) - np.array(right), left=np.array(left) + right, color="0.7",
                 label="straight / slow")  # fmt: skip
    for yi, n in zip(y, names, strict=True):
        axes[0].text(1.02, yi, f"{result[n]['head_on_two_modes']}/{result[n]['head_on_states']} two-mode",
                     va="center", fontsize=8)  # fmt: skip
    axes[0].set(xlim=(0, 1.35), yticks=y, yticklabels=names,
                title="head-on pedestrian (symmetric): share of decoded actions")  # fmt: skip
    axes[0].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.04), ncol=3)
    flips = [result[n]["mirror_flips"] / result[n]["mirror_states"] for n in names]
    lm = [result[n]["real_and_mirrored_left_majority"] for n in names]
    axes[1].barh(y + 0.18, flips, height=0.36, color="tab:green", label="side flips with the mirror (geometry)")
    axes[1].barh(y - 0.18, lm, height=0.36, color="tab:blue", label="left majority, real + mirrored states")
    axes[1].axvline(0.5, color="k", lw=0.5, ls=":")
    axes[1].set(xlim=(0, 1), title="real oncoming states and their mirror images")
    axes[1].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.04), ncol=1)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(result: dict, meta: dict) -> str:
    lines = [
        "# Multimodality probe: bases and the experts they were distilled from",
        "",
        f"`{meta['command']}`. Head-on: {meta['head_on_states']} symmetric states (one pedestrian straight "
        f"ahead, d in {list(DISTANCES)} m, robot speed in {list(ROBOT_SPEEDS)} m/s). Real made head-on and mirror: the "
        f"{meta['real_states']} real Corridor5 oncoming states of multimodality.py (see the script's docstring).",
        "",
        "| policy | samples/state | head-on: two-mode states | head-on: left / right share | real made "
        "head-on: two-mode states | real made head-on: left / right | mirror: side flips | real+mirrored: "
        "left majority | real+mirrored: two-mode states |",
        "|---|---:|---:|---|---:|---|---:|---:|---:|",
    ]
    for name, r in result.items():
        lines.append(
            f"| {name} | {r['samples_per_state']} | {r['head_on_two_modes']}/{r['head_on_states']} | "
            f"{r['head_on_mean_left_share']:.2f} / {r['head_on_mean_right_share']:.2f} | "
            f"{r['made_head_on_two_modes']}/{r['mirror_states']} | "
            f"{r['made_head_on_mean_left_share']:.2f} / {r['made_head_on_mean_right_share']:.2f} | "
            f"{r['mirror_flips']}/{r['mirror_states']} | {r['real_and_mirrored_left_majority']:.2f} | "
            f"{r['real_and_mirrored_two_modes']}/{2 * r['mirror_states']} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=24)
    ap.add_argument("--extra-base", action="append", default=[], metavar="NAME=PATH",
                    help="probe another base too (e.g. a longer distillation), shown as NAME")
    ap.add_argument("--plot", action="append", default=[], metavar="NAME",
                    help="also plot this policy's made-head-on states (<out stem>_made_head_on_<name>.png)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "base" / "multimodality_probe.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    noise = torch.randn(N_NOISE, 2, generator=torch.Generator().manual_seed(0))
    extra = {}
    for spec in args.extra_base:
        name, _, path = spec.partition("=")
        if not name or not path:
            raise SystemExit(f"--extra-base wants NAME=PATH, got {spec!r}")
        if name in BASES or name in EXPERTS or name in extra:
            raise SystemExit(f"--extra-base name {name!r} is already taken")
        extra[name] = Path(path).resolve()
    decoders = [Decoder(n, p, noise, is_base=True) for n, p in {**BASES, **extra}.items()]
    decoders += [Decoder(n, p, noise, is_base=False) for n, p in EXPERTS.items()]
    unknown = [n for n in args.plot if n not in {d.name for d in decoders}]
    if unknown:
        raise SystemExit(f"--plot names no probed policy: {unknown}")
    real = find_states(decoders[0].policy, "Corridor5", "holonomic", args.states, 500)
    result = probe(decoders, real)
    meta = {"command": "python experiments/multimodality_probe.py " + shlex.join(sys.argv[1:]),
            "side_margin": SIDE_MARGIN, "head_on_states": len(DISTANCES) * len(ROBOT_SPEEDS),
            "real_states": len(real), "real_states_from": "multi-seed QSM base rollouts (multimodality.py)"}  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": meta, "policies": result}, indent=2) + "\n")
    md = markdown(result, meta)
    args.out.with_suffix(".md").write_text(md)
    plot(result, args.out.with_suffix(".png"))
    # made-head-on states of the shipped multi-seed QSM base (as multimodality.py plots), plus any --plot
    by_name = {d.name: d for d in decoders}
    for k, name in enumerate(dict.fromkeys([decoders[0].name, *args.plot])):
        dec = by_name[name]
        shown = []
        for i, st in enumerate(real):
            obs = made_head_on(st["obs"], st["ped"])
            acts = dec.actions(obs, 200 + i)
            shown.append({**st, "obs": obs, "yaw": ROBOT_FRAME_YAW, "actions": acts,
                          "stats": mode_stats(acts, ROBOT_FRAME_YAW)})  # fmt: skip
        two = result[name]["made_head_on_two_modes"]
        suffix = "_made_head_on" + ("" if k == 0 else "_" + re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_"))
        plot_states(shown, noise.numpy(), args.out.with_name(args.out.stem + suffix + ".png"),
                    f"{name}, Corridor5 oncoming states made head-on: {two}/{len(shown)} with two modes "
                    "(robot frame, forward up)")  # fmt: skip
    print(md)


if __name__ == "__main__":
    main()
