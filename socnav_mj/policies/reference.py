"""Reference robot policies: CrowdNav's ORCA baseline and a straight-to-goal robot.

Both act from the gymnasium observation alone (robot frame), like a learned policy would, so
they run unchanged on every robot and task.

`ORCAPolicy` follows CrowdNav's ORCA robot (crowd_sim/envs/policy/orca.py with test.py's
settings): radius 0.3 + 0.01 m (the task's robot and pedestrian radii when built by
`make_policy(name, env)`), safety space 0, neighbour distance 10 m, at most 10 neighbours,
time horizon 5 s, preferred velocity towards the goal with magnitude min(1, distance) x v_pref.
It treats pedestrians as reciprocal ORCA agents, although with the robot invisible they do not
react to it; that mismatch is why CrowdNav's ORCA baseline collides.
"""

from __future__ import annotations

import math

import numpy as np
from navground import core


class StraightPolicy:
    """Head for the goal at full speed, ignoring everyone."""

    name = "straight"

    def reset(self) -> None:
        pass

    def act(self, obs: dict) -> np.ndarray:
        gx, gy = float(obs["robot"][0]), float(obs["robot"][1])
        dist = math.hypot(gx, gy)
        if dist < 1e-9:
            return np.zeros(2, dtype=np.float32)
        return np.array((gx / dist, gy / dist), dtype=np.float32)


class ORCAPolicy:
    """CrowdNav's ORCA robot, computed in the robot frame with navground's ORCA."""

    name = "orca"

    def __init__(
        self,
        max_speed: float = 1.0,
        radius: float = 0.3,
        safety_space: float = 0.0,
        neighbor_dist: float = 10.0,
        max_neighbors: int = 10,
        time_horizon: float = 5.0,
        dt: float = 0.25,
        ped_radius: float = 0.3,
    ) -> None:
        self.max_speed = max_speed
        self.dt = dt
        self.radius = radius
        self.ped_radius = ped_radius + 0.01  # CrowdNav inflates every rvo2 radius by 0.01
        behavior = core.behaviors.ORCABehavior()
        behavior.kinematics = core.kinematics.OmnidirectionalKinematics(max_speed, 10.0)
        behavior.radius = radius
        behavior.safety_margin = 0.01 + safety_space
        behavior.optimal_speed = max_speed
        behavior.horizon = neighbor_dist / 2.0  # navground's range is 2 x horizon
        behavior.time_horizon = time_horizon
        behavior.static_time_horizon = time_horizon
        behavior.set("max_neighbors", max_neighbors)
        self.behavior = behavior

    def reset(self) -> None:
        pass

    def act(self, obs: dict) -> np.ndarray:
        robot = np.asarray(obs["robot"], dtype=np.float64)
        peds = np.asarray(obs["pedestrians"], dtype=np.float64)
        mask = np.asarray(obs["mask"]) > 0.5
        b = self.behavior
        velocity = robot[3:5]
        b.position = (0.0, 0.0)  # robot frame: the robot sits at the origin
        b.orientation = 0.0
        b.velocity = velocity
        goal = robot[0:2]
        target = core.Target.Point(goal, 1e-3)
        target.speed = min(1.0, float(np.hypot(*goal))) * self.max_speed
        b.target = target
        b.environment_state.neighbors = [
            core.Neighbor(p[:2], self.ped_radius, p[2:] + velocity, i)
            for i, p in enumerate(peds)
            if mask[i]
        ]
        cmd = b.compute_cmd(self.dt, core.Frame.absolute)
        return np.clip(np.asarray(cmd.velocity, dtype=np.float32) / self.max_speed, -1.0, 1.0)
