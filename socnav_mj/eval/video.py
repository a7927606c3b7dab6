"""Top-down rendering with trails and convention boundaries, and mp4 writing through imageio.

Rendering needs an offscreen GL backend: `MUJOCO_GL=osmesa` on a CPU, `egl` on a GPU (set
before mujoco is imported; `socnav_mj` defaults to osmesa). One `mujoco.Renderer` is reused for
the whole episode and closed explicitly, so no GL context is left for the interpreter to tear
down at exit.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import mujoco
import numpy as np

from socnav_mj.suite.socnav import PEDESTRIAN_COLORS

ROBOT_TRAIL_RGBA = np.array([0.12, 0.32, 0.9, 0.9], dtype=np.float32)
BOUNDARY_RGBA = np.array([0.05, 0.05, 0.05, 1.0], dtype=np.float32)
FLOOR_RGBA = np.array([0.45, 0.45, 0.45, 1.0], dtype=np.float32)
TRAIL_Z = 0.02


class TopDownRenderer:
    """Renders a SocNavEnv from the `top` camera, with robot and pedestrian trails."""

    def __init__(self, env, width: int = 480, height: int = 480, trail_length: int = 40,
                 camera: str = "top", floor: tuple[float, float] | None = None,
                 view_height: float | None = None) -> None:
        """`floor`: (width, length) of an allowed floor centred on the origin, outlined dashed
        (the HITL task's area); `view_height`: metres the orthographic `camera` spans vertically
        (default: the scene's, 15.5 m for the simulated tasks)."""
        self.env = env.unwrapped
        model = self.env.physics.model.ptr
        if view_height is not None:
            model.cam_fovy[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)] = view_height
        self.floor = floor
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self.renderer = mujoco.Renderer(model, height=height, width=width, max_geom=20000)
        self.camera = camera
        self.trail_length = trail_length
        self.reset()

    def reset(self) -> None:
        self.robot_trail: list[np.ndarray] = []
        self.ped_trail: list[np.ndarray] = []
        self.record()

    def record(self) -> None:
        """Remember the current positions (called after every env step)."""
        task = self.env.task
        if task.scenario is None:
            return
        self.robot_trail.append(task.robot_state.position.copy())
        self.ped_trail.append(task.crowd.positions.copy())

    def _add_segment(self, scene, a, b, width: float, rgba) -> None:
        """Append a line from a to b (world xy) of `width` pixels to the scene."""
        if scene.ngeom >= scene.maxgeom:
            return
        # Lines (width in pixels) rather than capsules: a capsule is tessellated and hundreds of
        # them made an osmesa frame ten times slower.
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3),
                            np.eye(3).ravel(), rgba)
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, width,
                             np.array([a[0], a[1], TRAIL_Z]), np.array([b[0], b[1], TRAIL_Z]))
        scene.ngeom += 1

    def _add_boundaries(self, scene) -> None:
        cfg = self.env.config.reward
        if cfg.convention == "area":
            xs = (-cfg.area_half_width, cfg.area_half_width)
        elif cfg.convention in ("keep_left", "keep_right"):
            xs = (0.0,)  # the corridor's centre line
        else:
            return
        for x in xs:  # dotted: 0.25 m dashes every 0.5 m
            for y in np.arange(-7.5, 7.5, 0.5):
                self._add_segment(scene, (x, y), (x, y + 0.25), 2.0, BOUNDARY_RGBA)

    def _add_floor(self, scene) -> None:
        """The allowed floor's outline, dashed (0.3 m dashes every 0.45 m)."""
        w, length = self.floor[0] / 2, self.floor[1] / 2
        corners = [(-w, -length), (w, -length), (w, length), (-w, length), (-w, -length)]
        for a, b in zip(corners[:-1], corners[1:], strict=True):
            a, b = np.array(a), np.array(b)
            side = float(np.linalg.norm(b - a))
            for t in np.arange(0.0, side, 0.45):
                e = min(t + 0.3, side)
                self._add_segment(scene, a + (b - a) * t / side, a + (b - a) * e / side, 2.0,
                                  FLOOR_RGBA)

    def render(self) -> np.ndarray:
        env = self.env
        self.renderer.update_scene(env.physics.data.ptr, camera=self.camera)
        scene = self.renderer.scene
        self._add_boundaries(scene)
        if self.floor is not None:
            self._add_floor(scene)
        robot = self.robot_trail[-self.trail_length:]
        for a, b in zip(robot[:-1], robot[1:], strict=True):
            self._add_segment(scene, a, b, 4.0, ROBOT_TRAIL_RGBA)
        peds = self.ped_trail[-self.trail_length:]
        for i in range(env.task.num_pedestrians):
            rgba = np.array([*PEDESTRIAN_COLORS[i % len(PEDESTRIAN_COLORS)], 0.7], dtype=np.float32)
            for a, b in zip(peds[:-1], peds[1:], strict=True):
                if np.linalg.norm(b[i] - a[i]) < 2.0:  # no streak across a corridor re-entry
                    self._add_segment(scene, a[i], b[i], 2.0, rgba)
        return self.renderer.render().copy()

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None


#: smallest frame side written to mp4
MIN_VIDEO_SIZE = 16


def check_video_size(width: int, height: int) -> None:
    """Refuse a frame size libx264 cannot encode, before an episode is rendered for nothing.

    `write_mp4` keeps sizes as given (imageio's macro_block_size=1: no silent resize), and
    yuv420p stores colour at half resolution, so both sides must be even; below 16 pixels the
    encoder's macroblocks do not fit.
    """
    for side, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"video {side} must be an integer number of pixels, got {value!r}")
        if value < MIN_VIDEO_SIZE or value % 2:
            raise ValueError(
                f"video {side} {value} px cannot be encoded: it must be even and >= "
                f"{MIN_VIDEO_SIZE} (libx264 with yuv420p halves the colour planes)"
            )


def write_mp4(path: str | Path, frames: list[np.ndarray], fps: float) -> Path:
    """Write uint8 frames (H, W, 3) to an mp4 with imageio-ffmpeg (sizes kept as given).

    The video is written under a temporary name in the same folder and renamed into place when
    complete, so a failed encode never leaves a 0-byte or truncated file at `path` (nor replaces
    an older video there).
    """
    import imageio.v2 as imageio

    path = Path(path)
    if not frames:
        raise ValueError("no frames to write")
    shape = np.shape(frames[0])
    if len(shape) != 3 or shape[2] != 3:
        raise ValueError(f"frames must be (height, width, 3) arrays, got shape {shape}")
    check_video_size(int(shape[1]), int(shape[0]))
    for i, frame in enumerate(frames):
        if np.shape(frame) != shape:
            raise ValueError(f"frame {i} has shape {np.shape(frame)}, frame 0 has {shape}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".mp4")
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_name, 0o666 & ~umask)  # mkstemp's 0600 would outlive the rename
    try:
        imageio.mimwrite(tmp_name, frames, fps=fps, macro_block_size=1, codec="libx264",
                         quality=7, pixelformat="yuv420p")
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return path


def render_episode(env, policy, seed: int, max_frames: int | None = None) -> list[np.ndarray]:
    """Frames of one episode at the control rate (one per step, plus the initial state)."""
    obs, _ = env.reset(seed=seed)
    policy.reset()
    frames = [env.render()]
    done = False
    while not done and (max_frames is None or len(frames) < max_frames):
        obs, _, term, trunc, _ = env.step(policy.act(obs))
        frames.append(env.render())
        done = term or trunc
    return frames
