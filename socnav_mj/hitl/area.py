"""Where the HITL task lies on the floor: the task frame in the base's odom frame, and the area.

The task keeps its own frame (the simulated task's: the robot travels +y, left is -x, so the
convention rewards read positions exactly as in simulation); the base reports odometry in its
odom frame (or a map frame its localisation provides). `TaskFrame` is the rigid transform between
the two, fixed by one pose: where the task's start pose lies in odom. `Area` is the allowed floor,
a `width` x `length` rectangle centred on the task origin (the middle of the route).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from socnav_mj.hitl.link import Odometry
from socnav_mj.robots.base import RobotState


def wrap(angle: float) -> float:
    """`angle` in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class TaskFrame:
    """p_odom = R(theta) p_task + t, with the task's start pose mapped onto `start_in_odom`."""

    theta: float  # rad
    tx: float  # m
    ty: float  # m

    @classmethod
    def from_start(cls, start_in_odom: tuple[float, float, float],
                   task_start: tuple[float, float], task_yaw: float) -> TaskFrame:
        """The transform that puts the task's start (`task_start`, heading `task_yaw`) at the
        odom pose `start_in_odom` (x, y, yaw)."""
        xo, yo, yawo = (float(v) for v in start_in_odom)
        theta = wrap(yawo - task_yaw)
        c, s = math.cos(theta), math.sin(theta)
        return cls(theta, xo - (c * task_start[0] - s * task_start[1]),
                   yo - (s * task_start[0] + c * task_start[1]))

    def to_odom(self, x: float, y: float) -> tuple[float, float]:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return c * x - s * y + self.tx, s * x + c * y + self.ty

    def to_task(self, x: float, y: float) -> tuple[float, float]:
        c, s = math.cos(self.theta), math.sin(self.theta)
        dx, dy = x - self.tx, y - self.ty
        return c * dx + s * dy, -s * dx + c * dy

    def yaw_to_odom(self, yaw: float) -> float:
        return wrap(yaw + self.theta)

    def yaw_to_task(self, yaw: float) -> float:
        return wrap(yaw - self.theta)

    def robot_state(self, odom: Odometry) -> RobotState:
        """The task's view of an odometry sample: position and heading in the task frame and
        the world-frame (task) velocity the observation rotates back into the robot frame."""
        x, y = self.to_task(odom.x, odom.y)
        yaw = self.yaw_to_task(odom.yaw)
        c, s = math.cos(yaw), math.sin(yaw)
        return RobotState(position=np.array((x, y)), yaw=yaw,
                          velocity=np.array((c * odom.vx - s * odom.vy, s * odom.vx + c * odom.vy)))


@dataclass(frozen=True)
class Area:
    """The allowed floor in the task frame: |x| <= width / 2, |y| <= length / 2."""

    width: float
    length: float

    def contains(self, x: float, y: float, radius: float = 0.0) -> bool:
        """Whether a disc of `radius` at (x, y) lies inside the area."""
        return abs(x) + radius <= 0.5 * self.width and abs(y) + radius <= 0.5 * self.length

    def margin(self, x: float, y: float, radius: float = 0.0) -> float:
        """Distance from the disc's edge to the nearest side (negative outside)."""
        return min(0.5 * self.width - abs(x), 0.5 * self.length - abs(y)) - radius
