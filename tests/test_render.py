"""Offscreen rendering (the backend socnav_mj selects: EGL, then OSMesa) and mp4 output."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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


@pytest.mark.parametrize("size", [101, 8, 15])
def test_render_cli_refuses_a_bad_size_before_the_episode(tmp_path, monkeypatch, capsys, size):
    import socnav_mj.eval.video as video
    from socnav_mj.cli import main

    def no_episode(*args, **kwargs):
        raise AssertionError("the episode ran before the size was checked")

    monkeypatch.setattr(video, "render_episode", no_episode)
    out = tmp_path / "x.mp4"
    rc = main(["render", "--task", "Corridor5", "--policy", "straight", "--robot", "holonomic",
               "--size", str(size), "--out", str(out)])
    assert rc == 2
    assert f"video width {size} px cannot be encoded: it must be even and >= 16" in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_write_mp4_refuses_odd_frames_and_leaves_nothing(tmp_path):
    frames = [np.zeros((100, 101, 3), dtype=np.uint8)] * 3
    with pytest.raises(ValueError, match="video width 101 px cannot be encoded"):
        write_mp4(tmp_path / "odd.mp4", frames, fps=4)
    assert not list(tmp_path.iterdir())


def test_failed_encode_leaves_no_partial_file_and_keeps_the_old_video(tmp_path, monkeypatch):
    frames = [np.full((32, 32, 3), 80, dtype=np.uint8)] * 4
    path = write_mp4(tmp_path / "episode.mp4", frames, fps=4)
    before = path.read_bytes()
    assert len(before) > 0

    def broken_encoder(uri, *args, **kwargs):
        Path(uri).write_bytes(b"\x00" * 10)  # what a crashed ffmpeg leaves behind
        raise OSError("ffmpeg died")

    monkeypatch.setattr(imageio, "mimwrite", broken_encoder)
    with pytest.raises(OSError, match="ffmpeg died"):
        write_mp4(path, [np.zeros((32, 32, 3), dtype=np.uint8)] * 4, fps=4)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["episode.mp4"]
