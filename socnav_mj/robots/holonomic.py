"""The ideal CrowdNav-like omnidirectional robot.

CrowdNav's holonomic robot takes its action as its velocity for the whole step. Here the same
disc rides on world-frame slide joints with stiff velocity servos (see assets/holonomic.xml), so
the achieved velocity equals the command to within 0.1 %; the command is rotated from the robot
frame into the world frame by the (fixed) heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from socnav_mj.robots.base import Robot


@dataclass
class HolonomicRobot(Robot):
    name: str = "holonomic"
    scene_file: str = "scene_holonomic.xml"

    def bind(self, physics) -> None:
        super().bind(physics)
        model = physics.model
        self._ux = model.name2id("robot_vx", "actuator")
        self._uy = model.name2id("robot_vy", "actuator")

    def apply_command(self, physics, command: np.ndarray) -> None:
        yaw = self._qpos.item(self._qyaw)
        c, s = math.cos(yaw), math.sin(yaw)
        vx, vy = float(command[0]), float(command[1])
        ctrl = self._ctrl
        ctrl[self._ux] = c * vx - s * vy
        ctrl[self._uy] = s * vx + c * vy
