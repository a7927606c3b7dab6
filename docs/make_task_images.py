"""Render one top-down frame of every task into docs/img/ (used by README.md).

    MUJOCO_GL=egl .venv/bin/python docs/make_task_images.py      # or MUJOCO_GL=osmesa on a CPU

Each frame is test case seed 1000 after a few steps of the ORCA reference robot, so the trails
show where the robot and the pedestrians are heading. Also writes docs/img/tasks.png, the six
frames side by side.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import imageio.v3 as iio
import numpy as np

import socnav_mj  # noqa: F401  (sets a default MUJOCO_GL and registers the tasks)
from socnav_mj.gym import SocNavEnv
from socnav_mj.policies import make_policy

TASKS = ["Circle15", "Square30", "Corridor5", "Corridor5Area", "Corridor5KeepLeft",
         "Corridor5KeepRight"]


def render_task(task: str, seed: int, steps: int, size: int) -> np.ndarray:
    env = SocNavEnv(task=task, render_mode="rgb_array", render_size=(size, size))
    try:
        policy = make_policy("orca", env)
        obs, _ = env.reset(seed=seed)
        policy.reset()
        for _ in range(steps):
            obs, _, terminated, truncated, _ = env.step(policy.act(obs))
            if terminated or truncated:
                break
        return np.asarray(env.render())
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).parent / "img"))
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=8, help="ORCA steps before the frame (0.25 s each)")
    parser.add_argument("--size", type=int, default=320)
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frames = []
    for task in TASKS:
        frame = render_task(task, args.seed, args.steps, args.size)
        iio.imwrite(out / f"{task}.png", frame)
        frames.append(frame)
        print(f"wrote {out / f'{task}.png'}")
    gap = np.full((args.size, 4, 3), 255, dtype=np.uint8)
    strip = np.concatenate([x for f in frames for x in (f, gap)][:-1], axis=1)
    iio.imwrite(out / "tasks.png", strip)
    print(f"wrote {out / 'tasks.png'}")


if __name__ == "__main__":
    main()
