"""Fig. hitl_simulation: one HITL episode from the virtual crowd's side and from the base's.

    python experiments/hitl_overview.py [--task Corridor5KeepLeft] [--seed 2004] \
        [--out results/hitl/overview] [--size 480]

The shipped base drives one episode of the HITL task on the in-process stand-in (the same
`HitlEnv` and safety layer as over DDS). Each control period gives one frame of two panels:
- left, what RViz2 or the live view shows of `/socnav/markers`: the task top-down
  (`HitlEnv.render`), the virtual pedestrians, the robot where its odometry puts it, trails, the
  convention's centre line and the allowed floor;
- right, the base itself: the stand-in's MuJoCo rover (chassis, wheels, rollers: the physics
  behind the odometry) from a camera that follows it, with the virtual pedestrians and the goal
  drawn into its scene as translucent cylinders at their odom positions, as a person at the
  robot would have to imagine them.
Writes `overview.mp4` (imageio, 4 fps: one frame per control period), `overview.png` (the
middle frame) and `overview.json` (the episode's outcome).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.eval.video import write_mp4  # noqa: E402
from socnav_mj.hitl.env import GOAL_RGBA, PEDESTRIAN_RGBA, HitlEnv  # noqa: E402
from socnav_mj.hitl.settings import load_settings  # noqa: E402
from socnav_mj.hitl.sim import BaseConfig, InProcessLink, SimulatedBase  # noqa: E402
from socnav_mj.pipeline.adapt import load_base  # noqa: E402
from socnav_mj.suite.socnav import PEDESTRIAN_COLORS  # noqa: E402

MARKER_ALPHA = 0.45


class RoverView:
    """The stand-in's rover from a following camera, with the virtual crowd drawn in."""

    def __init__(self, base: SimulatedBase, width: int, height: int) -> None:
        import mujoco  # after socnav_mj, which picks the offscreen GL backend MuJoCo reads at import

        self.mj = mujoco
        model = base.physics.model.ptr
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self.base, self.data = base, base.physics.data.ptr
        self.renderer = mujoco.Renderer(model, height=height, width=width, max_geom=2000)
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.distance, self.camera.elevation = 7.5, -48.0
        self.direction = np.array([1.0, 0.0])

    def aim(self, route: np.ndarray) -> None:
        """Look along the route (a vector in odom: from the start to the goal)."""
        self.direction = route / np.linalg.norm(route)
        self.camera.azimuth = float(np.degrees(np.arctan2(route[1], route[0])))

    def render(self, robot_xy: tuple[float, float], markers) -> np.ndarray:
        mujoco = self.mj
        ahead = np.asarray(robot_xy) + 2.0 * self.direction  # behind the rover, looking ahead
        self.camera.lookat[:] = (ahead[0], ahead[1], 0.3)
        self.renderer.update_scene(self.data, camera=self.camera)
        scene = self.renderer.scene
        peds = [c for c in markers if c.rgba == PEDESTRIAN_RGBA]
        goal = [c for c in markers if c.rgba == GOAL_RGBA]
        colours = [(*PEDESTRIAN_COLORS[i % len(PEDESTRIAN_COLORS)], MARKER_ALPHA)  # as on the left
                   for i in range(len(peds))] + [(*GOAL_RGBA[:3], 0.8)] * len(goal)
        for c, rgba in zip(peds + goal, colours, strict=True):
            if scene.ngeom >= scene.maxgeom:
                break
            geom = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CYLINDER,  # size: radius, half-height
                                np.array([c.radius, c.height / 2, 0.0]),
                                np.array([c.x, c.y, c.height / 2]), np.eye(3).ravel(),
                                np.array(rgba, dtype=np.float32))
            scene.ngeom += 1
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="Corridor5KeepLeft")
    ap.add_argument("--seed", type=int, default=2004)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "hitl" / "overview")
    ap.add_argument("--size", type=int, default=480, help="side of each panel in pixels (even)")
    args = ap.parse_args(argv)
    settings = load_settings()
    link = InProcessLink(SimulatedBase(BaseConfig.from_settings(settings.standin, seed=args.seed,
                                                                start=settings.area.start_pose)))
    env = HitlEnv(args.task, link=link, settings=settings, render_mode="rgb_array",
                  render_size=(args.size, args.size), owns_link=True)
    rover = RoverView(link.base, args.size, args.size)
    policy = load_base(None)
    frames = []
    try:
        obs, info = env.reset(seed=args.seed)
        sc = env.task.scenario
        rover.aim(np.subtract(env.frame.to_odom(*map(float, sc.robot_goal)),
                              env.frame.to_odom(*map(float, sc.robot_start))))
        done = False
        while True:
            odom = link.latest()
            frames.append(np.concatenate([env.render(), rover.render((odom.x, odom.y),
                                                                     env._markers(odom))], axis=1))
            if done:
                break
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            done = terminated or truncated
    finally:
        rover.close()
        env.close()
    args.out.mkdir(parents=True, exist_ok=True)
    video = write_mp4(args.out / "overview.mp4", frames, fps=env.metadata["render_fps"])
    import imageio.v2 as imageio

    still = len(frames) // 2
    imageio.imwrite(args.out / "overview.png", frames[still])
    result = {"task": args.task, "seed": args.seed, "frames": len(frames), "still_frame": still,
              "success": bool(info["is_success"]), "collision": bool(info["collision"]),
              "nav_time": float(info["nav_time"]), "video": str(video.relative_to(ROOT))
              if video.is_relative_to(ROOT) else str(video)}
    (args.out / "overview.json").write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
