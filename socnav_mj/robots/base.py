"""The robot as a swappable part of every task.

A robot owns its MJCF scene file and knows how to turn a body-frame velocity command into
actuator controls. The task never looks inside: it calls `reset`, `apply_command`, `pose` and
`velocity`, so the ideal holonomic disc and the wheel-level mecanum rover run the same Task code.

Conventions shared by every robot:
- the robot's root body is named ``robot`` and its first three joints are ``robot_x``,
  ``robot_y`` (world-frame slides) and ``robot_yaw`` (hinge about +z);
- the robot frame is the chassis frame: +x forward, +y to the left;
- `apply_command` receives the command already clipped to the task's maximum speed.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from socnav_mj._paths import ASSETS_DIR


@dataclass
class RobotState:
    """Planar pose and world-frame velocity of the chassis."""

    position: np.ndarray  # (2,) world frame [m]
    yaw: float  # [rad]
    velocity: np.ndarray  # (2,) world frame [m/s]


@dataclass
class Robot(abc.ABC):
    """Base class of the robots a task can carry."""

    radius: float = 0.3
    #: Extra knobs read from a dynamics profile (latency, motor derating, ...); robot specific.
    dynamics: dict = field(default_factory=dict)

    name: str = "robot"
    scene_file: str = ""

    @property
    def scene_path(self) -> Path:
        return ASSETS_DIR / self.scene_file

    def configure_spec(self, spec) -> None:  # noqa: B027 - optional hook
        """Edit the mujoco.MjSpec before compilation (dynamics profiles use this)."""

    def bind(self, physics) -> None:
        """Cache joint/actuator addresses once the model is compiled."""
        model = physics.model
        self._qx = int(model.jnt_qposadr[model.name2id("robot_x", "joint")])
        self._qy = int(model.jnt_qposadr[model.name2id("robot_y", "joint")])
        self._qyaw = int(model.jnt_qposadr[model.name2id("robot_yaw", "joint")])
        self._vx = int(model.jnt_dofadr[model.name2id("robot_x", "joint")])
        self._vy = int(model.jnt_dofadr[model.name2id("robot_y", "joint")])
        self._vyaw = int(model.jnt_dofadr[model.name2id("robot_yaw", "joint")])
        self._adjacent = self._qy == self._qx + 1 and self._vy == self._vx + 1
        # numpy views into MjData: reading them costs no wrapper lookups on the hot path
        self._qpos = physics.data.qpos
        self._qvel = physics.data.qvel
        self._ctrl = physics.data.ctrl

    def reset(self, physics, position: np.ndarray, yaw: float) -> None:
        """Place the robot at rest at `position` with heading `yaw` (call inside reset_context)."""
        qpos = physics.data.qpos
        qpos[self._qx] = position[0]
        qpos[self._qy] = position[1]
        qpos[self._qyaw] = yaw
        physics.data.qvel[:] = 0.0
        physics.data.ctrl[:] = 0.0

    def state(self, physics) -> RobotState:
        qpos, qvel = self._qpos, self._qvel
        if self._adjacent:  # robot_x, robot_y next to each other: one slice copy each
            qx, vx = self._qx, self._vx
            return RobotState(qpos[qx:qx + 2].copy(), qpos.item(self._qyaw),
                              qvel[vx:vx + 2].copy())
        return RobotState(
            position=np.array((qpos[self._qx], qpos[self._qy])),
            yaw=float(qpos[self._qyaw]),
            velocity=np.array((qvel[self._vx], qvel[self._vy])),
        )

    def yaw_rate(self, physics) -> float:
        return float(physics.data.qvel[self._vyaw])

    @abc.abstractmethod
    def apply_command(self, physics, command: np.ndarray) -> None:
        """Write actuator controls for a body-frame velocity command (vx, vy) in m/s."""
