"""How good is the base where the noise actor goes? Base success with noises from wider distributions.

    python experiments/base_noise_tails.py --base assets/policies/base_provisional_orca_il.pt \
        --tasks Circle15 Corridor5Area --episodes 50 --out results/dsrl/base_noise_tails.md

DSRL's performance-preservation argument is that every noise decodes to an action of the base's
repertoire. If that holds, steering cannot cost much success even before the critics are accurate.
This plays the frozen base (mecanum rover) with w ~ clip(s * N(0, I), -3, 3) for several scales s
(s = 1 is the base itself; s = 3 puts most noises near the box edge, where an early DSRL actor
drifted) on the same validation seeds, so the rows differ only in the noise scale.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np  # noqa: E402
import torch  # noqa: E402

from socnav_mj.algos.replay import obs_to_torch  # noqa: E402
from socnav_mj.eval.rollout import run_episode  # noqa: E402
from socnav_mj.gym import SocNavEnv  # noqa: E402
from socnav_mj.policies import load_base_policy  # noqa: E402


class ScaledNoise:
    """The base with w = clip(scale * N(0, I), -bound, bound), its own seeded noise stream."""

    def __init__(self, base, scale: float, bound: float, seed: int) -> None:
        self.dp, self.scale, self.bound = base.policy, scale, bound
        self.gen = torch.Generator().manual_seed(seed)

    def reset(self) -> None:
        pass

    @torch.no_grad()
    def act(self, obs):
        o, _ = obs_to_torch(obs, "cpu")
        w = (self.scale * torch.randn(1, self.dp.action_dim, generator=self.gen)).clamp(-self.bound, self.bound)
        return self.dp.decode(self.dp.encode(o), w)[0].numpy()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default=None, help="base checkpoint (default: the shipped one)")
    ap.add_argument("--tasks", nargs="+", default=["Circle15", "Corridor5Area"])
    ap.add_argument("--scales", nargs="+", type=float, default=[0.0, 1.0, 2.0, 3.0, 10.0])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--first-seed", type=int, default=500)
    ap.add_argument("--robot", default="mecanum")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    base = load_base_policy(args.base)
    lines = [f"base: `{args.base or 'shipped'}`, robot {args.robot}, seeds {args.first_seed}.."
             f"{args.first_seed + args.episodes - 1}; w = clip(s N(0, I), -3, 3)", "",
             "| task | scale s | mean norm of w | success | collision | timeout | nav time [s] |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for task in args.tasks:
        env = SocNavEnv(task=task, robot=args.robot)
        for s in args.scales:
            pol = ScaledNoise(base, s, 3.0, seed=12345)
            eps = [run_episode(env, pol, args.first_seed + i) for i in range(args.episodes)]
            w = (s * torch.randn(4096, 2, generator=torch.Generator().manual_seed(0))).clamp(-3, 3)
            nav = [e.nav_time for e in eps if e.success]
            lines.append(f"| {task} | {s:g} | {w.norm(dim=1).mean():.2f} | {np.mean([e.success for e in eps]):.2f} | "
                         f"{np.mean([e.collision for e in eps]):.2f} | {np.mean([e.timeout for e in eps]):.2f} | "
                         f"{np.mean(nav) if nav else float('nan'):.1f} |")  # fmt: skip
            print(lines[-1], flush=True)
        env.close()
    text = "\n".join(lines) + "\n"
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
