"""The main job (`make demo`): DSRL adapts the shipped base policy to Corridor5KeepRight on the mecanum rover.

    python -m socnav_mj.demo [--episodes 80] [--window 20] [--out runs/demo] [--base PATH]

A short budget (a few minutes on 2 cores, start-up included): one seed, `--episodes` training episodes
with the paired base reference (socnav_mj.pipeline.adapt), then in `--out`:
  curves.png           differences from the base per window (success, nav time, return, violations)
  trajectories.png     3 final-window episodes, base vs DSRL (robot black, pedestrians coloured)
  base_vs_dsrl.mp4     one final-window episode seed, base (left) and the final DSRL policy (right)
  metrics.json / .md   the protocol's analysis and a table
and prints a summary. The paper runs 5,000 episodes x 5 seeds; this demo shows the pipeline and the
first trend, not converged numbers (see results/dsrl/ for the longer runs).
Why these defaults: 80 mecanum episodes x ~40 steps at ~25 DSRL updates/s (UTD 1) is ~2-3 min on this
CPU; the warm-up is cut to 300 steps (~8 episodes) and the window to 20 so that 4 points appear.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

TASK = "Corridor5KeepRight"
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
    args = p.parse_args(argv)
    t0 = time.perf_counter()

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
    settings = AdaptSettings(task=TASK, method="dsrl", base=str(base_path), robot="mecanum",
                             episodes=args.episodes, overrides={"learning_starts": args.learning_starts},
                             traj_window=min(args.window, args.episodes))
    print(f"DSRL on {TASK} (mecanum rover), base {base_path} ({base.checksum()[:12]}), "
          f"{args.episodes} episodes, seed {args.seed} -> {out}", flush=True)
    resume = (run / f"seed_{args.seed}" / "checkpoint.pt").exists()
    result = adapt(settings, [args.seed], run, resume=resume, window=args.window, base=base)
    t_train = time.perf_counter() - t0

    analysis = analyse_run(run, window=args.window, task=TASK)
    seed_dir = run / f"seed_{args.seed}"
    curves = plot_learning_curves({TASK: analysis}, out / "curves.png")
    episodes = select_episodes(seed_dir, 3, window=args.window)
    traj = plot_trajectories([(TASK, seed_dir, episodes)], out / "trajectories.png")
    js, md = write_summary({TASK: analysis}, out, name="metrics")
    video = None
    if not args.no_video and episodes:
        from socnav_mj.pipeline.adapt import train_seed

        agent = load_agent(seed_dir, base)
        video = render_side_by_side(seed_dir, agent, train_seed(args.seed, episodes[0]), out / "base_vs_dsrl.mp4")
    wall = time.perf_counter() - t0
    print(format_final(result))
    print(f"wrote {curves}, {traj}, {js}, {md}" + (f", {video}" if video else ""))
    print(f"training {t_train:.0f} s, total {wall:.0f} s; base checksum unchanged: "
          f"{result['runs'][0]['base_checksum'] == base.checksum()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
