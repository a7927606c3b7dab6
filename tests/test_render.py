"""Offscreen rendering (the backend socnav_mj selects: EGL, then OSMesa) and mp4 output."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium
import imageio.v2 as imageio
import numpy as np
import pytest

from socnav_mj.eval.video import render_episode, write_mp4
from socnav_mj.policies import StraightPolicy

ROBOTS = ["holonomic"]
try:
    import socnav_mj.robots.mecanum  # noqa: F401

    ROBOTS.append("mecanum")
except ImportError:  # pragma: no cover
    pass


def _project(physics, xy, width, height):
    """Pixel (row, col) of world point xy in the orthographic top camera."""
    model = physics.model
    cam = model.name2id("top", "camera")
    extent = model.cam_fovy[cam]  # orthographic: fovy is the view height in metres
    scale = height / extent
    cx, cy = physics.data.cam_xpos[cam][:2]
    return int(round(height / 2 - (xy[1] - cy) * scale)), int(round(width / 2 + (xy[0] - cx) * scale))


@pytest.mark.parametrize("robot", ROBOTS)
def test_robot_colour_where_the_robot_projects(robot):
    env = gymnasium.make("socnav_mj/Circle15-v0", robot=robot, render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8
    row, col = _project(env.physics, env.task.robot_state.position, 480, 480)
    patch = frame[row - 2 : row + 3, col - 2 : col + 3].reshape(-1, 3).astype(int)
    blue = (patch[:, 2] > patch[:, 0] + 60) & (patch[:, 2] > patch[:, 1] + 40)
    assert blue.mean() > 0.5, f"no robot blue at {(row, col)}: {patch.mean(0)}"
    # and not everywhere: the opposite corner of the arena is floor, not robot
    corner = frame[5:15, 5:15].reshape(-1, 3).astype(int)
    assert not np.any((corner[:, 2] > corner[:, 0] + 60) & (corner[:, 2] > corner[:, 1] + 40))
    env.close()


def test_mp4_reads_back_with_every_frame(tmp_path):
    env = gymnasium.make(
        "socnav_mj/Corridor5Area-v0", robot="holonomic", render_mode="rgb_array", render_size=(160, 160),
        num_pedestrians=0,
    ).unwrapped
    frames = render_episode(env, StraightPolicy(), seed=0, max_frames=12)
    env.close()
    path = write_mp4(tmp_path / "episode.mp4", frames, fps=4)
    back = imageio.mimread(path)
    assert len(back) == len(frames) == 12
    assert back[0].shape == (160, 160, 3)


def test_render_cli_writes_video(tmp_path):
    out = tmp_path / "x.mp4"
    proc = subprocess.run(
        [sys.executable, "-m", "socnav_mj.cli", "render", "--task", "Corridor5", "--policy",
         "straight", "--robot", "holonomic", "--seed", "1000", "--size", "128", "--out", str(out),
         "--json"],
        capture_output=True, text=True, timeout=300, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert "Traceback" not in proc.stderr  # renderers closed cleanly at exit
    assert len(imageio.mimread(out)) == result["frames"] >= 2


def test_no_render_without_render_mode():
    env = gymnasium.make("socnav_mj/Circle15-v0", robot="holonomic").unwrapped
    env.reset(seed=0)
    assert env.render() is None
    from socnav_mj.gym import SocNavEnv

    with pytest.raises(ValueError, match="render_mode"):
        SocNavEnv("Circle15", robot="holonomic", render_mode="human")
