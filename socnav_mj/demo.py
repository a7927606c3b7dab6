"""The main job (`make demo`): DSRL adapts the shipped base policy to Corridor5KeepRight on the mecanum rover.

    python -m socnav_mj.demo [--episodes 80] [--window 20] [--out runs/demo] [--base PATH] [--no-video] [--preset NAME] [--task NAME]

A short budget (under 5 minutes on 2 cores, start-up included): one seed, `--episodes` training
episodes with the paired base reference (socnav_mj.pipeline.adapt), DSRL with the project's default
hyperparameters (`baselines/dsrl.toml`: the +-1 noise box), then in `--out`:
  curves.png           differences from the base per window (success, nav time, return, violations)
  trajectories.png     3 final-window episodes, base vs DSRL (robot black, pedestrians coloured)
  base_vs_dsrl.mp4     one final-window episode seed, base (left) and the final DSRL policy (right)
  metrics.json / .md   the protocol's analysis and a table
  summary.txt          the one-screen summary the demo prints at the end
Offscreen rendering is checked before training, so a machine that cannot write the video fails in
a second with what to install, not after the run (`--no-video` skips the video and the check).
The paper runs 5,000 episodes x 5 seeds; this demo shows the pipeline and the first trend, not
converged numbers (docs/results.md has the longer runs).
Why these defaults: 80 mecanum episodes x ~40 steps at ~25 DSRL updates/s (UTD 1) is ~3 min on this
CPU; the warm-up is cut to 300 steps (~8 episodes) and the window to 20 so that 4 points appear.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

#: v0, the crowd (navground's ORCA) the shipped base and every committed DSRL result were made on. On
#: v1 (CrowdNav-exact ORCA) the same seed-0 demo ends level with the base but dips 4 episodes in 20
#: below it in its second window (docs/results.md); the bases are to be rebuilt on v1 first.
TASK = "Corridor5KeepRight-v0"
BUILD_BASE = ("socnav-mj build-base --algo qsm --seeds 0 1 2 --out runs/base_qsm "
              "--export assets/policies/base_qsm_multiseed.pt")


def _label(frame: np.ndarray, text: str) -> np.ndarray:
    """Write `text` in the top-left corner (Pillow ships with imageio)."""
    try:
        from PIL import Image, ImageDraw
    except ImportError:  # pragma: no cover
        return frame
    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    draw.rectangle((0, 0, 8 + 7 * len(text), 18), fill=(255, 255, 255))
    draw.text((4, 3), text, fill=(0, 0, 0))
    return np.asarray(img)


def render_side_by_side(seed_dir: Path, agent, env_seed: int, out: Path, size: int = 320) -> Path:
    """mp4 of episode `env_seed`: the unsteered base (its logged noise stream) left, DSRL right."""
    from socnav_mj.eval.video import render_episode, write_mp4
    from socnav_mj.gym import SocNavEnv
    from socnav_mj.pipeline.adapt import base_noise

    class _View:
        def __init__(self, act):
            self.act = act

        def reset(self) -> None:
            pass

    cfg = json.loads((seed_dir / "config.json").read_text())["settings"]
    clips = []
    gen = base_noise(env_seed)
    for name, policy in (("base", _View(lambda o: agent.act_base(o, gen))), ("DSRL", _View(agent.act))):
        env = SocNavEnv(task=cfg["task"], robot=cfg["robot"], render_mode="rgb_array", render_size=(size, size))
        try:
            frames = render_episode(env, policy, seed=env_seed)
            info = env.task.info()
        finally:
            env.close()
        res = "success" if info["is_success"] else ("collision" if info["collision"] else "timeout")
        clips.append([_label(f, f"{name}: {res}") for f in frames])
    n = max(len(c) for c in clips)
    clips = [c + [c[-1]] * (n - len(c)) for c in clips]
    frames = [np.concatenate([a, np.full((a.shape[0], 6, 3), 255, np.uint8), b], axis=1)
              for a, b in zip(*clips, strict=True)]
    return write_mp4(out, frames, fps=4)


def main(argv: list[str] | None = None) -> int:
    """Run the demo; returns the exit status (2 with a clear message if the base is missing)."""
    p = argparse.ArgumentParser(prog="python -m socnav_mj.demo", description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=80)
    p.add_argument("--window", type=int, default=20)
    p.add_argument("--learning-starts", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/demo")
    p.add_argument("--base", default=None, help="base checkpoint (default: the shipped one)")
    p.add_argument("--no-video", action="store_true")
    p.add_argument("--preset", default=None,
                   help="a [presets.NAME] table of baselines/dsrl.toml, e.g. paper_box (the paper's +-3 box)")
    p.add_argument("--task", default=TASK, help=f"the task (default {TASK}; e.g. Corridor5KeepRight-v1)")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    if not args.no_video:
        from socnav_mj.rendering import RenderingUnavailableError, check_rendering

        try:
            backend = check_rendering()
        except RenderingUnavailableError as exc:
            print(f"socnav-mj demo: error: {exc} (or run with --no-video)", file=sys.stderr)
            return 2
        print(f"offscreen rendering: MUJOCO_GL={backend.name}", flush=True)

    import torch

    torch.set_num_threads(1)
    from socnav_mj.eval.plots import (
        plot_learning_curves,
        plot_trajectories,
        select_episodes,
        write_summary,
    )
    from socnav_mj.eval.protocol import analyse_run, format_final
    from socnav_mj.pipeline.adapt import AdaptSettings, adapt, load_agent
    from socnav_mj.policies.base import DEFAULT_BASE, load_base_policy, shipped_base_path

    if args.base:
        base_path = Path(args.base)
    else:  # the multi-seed QSM base, or the provisional ORCA-demonstration base until it exists
        try:
            base_path = shipped_base_path()
        except FileNotFoundError:
            base_path = DEFAULT_BASE
    if not base_path.is_file():
        others = sorted(p for p in base_path.parent.glob("*.pt") if p != base_path) if base_path.parent.is_dir() else []
        hint = "".join(f"\n    python -m socnav_mj.demo --base {p}" for p in others)
        print(f"socnav-mj demo: error: the base policy {base_path} is missing.\n"
              f"Build it with:\n    {BUILD_BASE}\n(or pass --base PATH to a DiffusionPolicy checkpoint"
              + (f"; other bases found:{hint}" if hint else "") + ")", file=sys.stderr)
        return 2
    base = load_base_policy(base_path)
    if base_path.name.startswith("base_provisional"):
        print(f"note: {base_path.name} is the PROVISIONAL base (ORCA demonstrations), not the "
              "paper's multi-seed QSM base, (README: Base policy)",
              flush=True)
    out = Path(args.out)
    run = out / "run"
    settings = AdaptSettings(task=args.task, method="dsrl", base=str(base_path), robot="mecanum",
                             preset=args.preset,
                             episodes=args.episodes, overrides={"learning_starts": args.learning_starts},
                             traj_window=min(args.window, args.episodes))
    print(f"DSRL on {args.task} (mecanum rover), base {base_path} ({base.checksum()[:12]}), "
          f"{args.episodes} episodes, seed {args.seed} -> {out}", flush=True)
    resume = (run / f"seed_{args.seed}" / "checkpoint.pt").exists()
    result = adapt(settings, [args.seed], run, resume=resume, window=args.window, base=base)
    t_train = time.perf_counter() - t0

    analysis = analyse_run(run, window=args.window, task=args.task)
    seed_dir = run / f"seed_{args.seed}"
    curves = plot_learning_curves({args.task: analysis}, out / "curves.png")
    episodes = select_episodes(seed_dir, 3, window=args.window)
    traj = plot_trajectories([(args.task, seed_dir, episodes)], out / "trajectories.png")
    js, md = write_summary({args.task: analysis}, out, name="metrics")
    video = None
    if not args.no_video and episodes:
        from socnav_mj.pipeline.adapt import train_seed

        agent = load_agent(seed_dir, base)
        video = render_side_by_side(seed_dir, agent, train_seed(args.seed, episodes[0]), out / "base_vs_dsrl.mp4")
    wall = time.perf_counter() - t0
    unchanged = result["runs"][0]["base_checksum"] == base.checksum()
    text = summary_screen(analysis, args, t_train, wall, unchanged)
    (out / "summary.txt").write_text(text + "\n")
    print(format_final(result))
    print(f"wrote {curves}, {traj}, {js}, {md}, {out / 'summary.txt'}" + (f", {video}" if video else ""))
    print()
    print(text)
    return 0


def summary_screen(analysis: dict, args: argparse.Namespace, t_train: float, wall: float,
                   base_unchanged: bool) -> str:
    """Base vs adapted in the final window, and the worst window, as a person reads it."""
    final = analysis["final"]
    diff = analysis["diff"]["success_rate"]["mean"]
    ends = analysis["episodes"]
    worst = int(np.argmin(diff))
    w = args.window
    rows = [("success rate", "success_rate", "{:.2f}", "{:+.2f}"),
            ("navigation time [s]", "nav_time", "{:.1f}", "{:+.1f}"),
            ("violations per step", "violation_rate", "{:.3f}", "{:+.3f}"),
            ("collision rate", "collision_rate", "{:.2f}", "{:+.2f}"),
            ("return", "return", "{:.2f}", "{:+.2f}")]  # fmt: skip
    lines = [f"DSRL on {args.task}, mecanum rover, seed {args.seed}: {args.episodes} training episodes, "
             f"each paired with the unsteered base on the same scenario",
             f"final window (episodes {final['episodes'] - w + 1}..{final['episodes']}):",
             f"  {'':<21}{'base':>8}{'DSRL':>8}{'change':>9}"]  # fmt: skip
    for label, key, fmt, dfmt in rows:
        e = final[key]
        lines.append(f"  {label:<21}{fmt.format(e['base']):>8}{fmt.format(e['adapted']):>8}"
                     f"{dfmt.format(e['diff']):>9}")  # fmt: skip
    lines.append(f"worst {w}-episode window: success {diff[worst]:+.2f} against the base "
                 f"(episodes {ends[worst] - w + 1}..{ends[worst]}); every window: "
                 + " ".join(f"{d:+.2f}" for d in diff))  # fmt: skip
    lines.append(f"frozen base unchanged: {'yes' if base_unchanged else 'NO'}; training {t_train:.0f} s, "
                 f"total {wall:.0f} s")  # fmt: skip
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
