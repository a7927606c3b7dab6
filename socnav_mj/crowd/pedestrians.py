"""Pedestrian motion: CrowdNav-exact ORCA (`orca.OrcaCrowd`) or navground's C++ world loop.

Model "orca" (the tasks' crowd from task version v1) moves pedestrians exactly as CrowdNav's
ORCA humans do: each step, CrowdNav's preferred velocity (towards the goal, min(1, distance)
m/s), one synchronous RVO2 solve, then p += v dt, all in one compiled call (`OrcaCrowd.advance`).
No navground world is built; `reset` and `teleport` only set arrays. With `robot_visible` the robot
is an extra sensed RVO2 agent (its body radius + CrowdNav's 0.01 m), not solved for.

Models "orca_navground" (the tasks' crowd at v0), "social_force" and "hrvo" run navground.
One `navground.sim.World` holds every pedestrian; `Crowd.step` is one `world.update(dt)` call,
so the per-agent work (neighbour search, ORCA's linear programs) runs in C++. The only Python per
step is reading positions back (about 0.8 us per agent through navground's bindings, as much again
as the update itself on Circle15), and re-targeting the few pedestrians within 1 m of
their goals (below).

"orca_navground" uses CrowdNav's settings for ORCA humans (crowd_sim/envs/policy/orca.py): radius
0.3 m (+0.01 m, as CrowdNav inflates every rvo2 radius), preferred speed 1 m/s, neighbour distance 10 m (navground's
range is 2 x horizon, so horizon 5), at most 10 neighbours, time horizon 5 s. CrowdNav's preferred
velocity points at the goal with magnitude min(1, distance): we reproduce it by setting the
target speed of every pedestrian within 1 m of its goal to its distance, so it slows down and
keeps reacting instead of parking. Known residual differences (docs/crowd.md): navground
caps the ORCA speed at |preferred velocity| where CrowdNav caps it at v_pref, inflates only the
agent's own radius, computes in float32, and pushes overlapping neighbours out to a small gap.
navground's `desired_velocity_towards_point` at the agent's own position returns garbage; the
point target's 1e-3 m tolerance keeps a pedestrian on its goal off it (it stays put; tested).

The robot is invisible to pedestrians by default (CrowdNav's default). With `robot_visible`, the
robot is an extra navground agent whose pose and velocity we overwrite from MuJoCo before every
update, so pedestrians see it as a reciprocal ORCA neighbour.
"""

from __future__ import annotations

import math

import numpy as np
from navground import core, sim

from socnav_mj.crowd.orca import OrcaCrowd

#: "orca": CrowdNav-exact ORCA (`OrcaCrowd`); "orca_navground": navground's ORCA behaviour (the
#: crowd of task version v0, which crowds more: close pairs on 11-34 % of steps vs CrowdNav's
#: 0.7-4.8 %); "social_force", "hrvo": navground's behaviours
CROWD_MODELS = ("orca", "orca_navground", "social_force", "hrvo")
_BEHAVIOR_TYPES = {"orca_navground": "ORCA", "social_force": "SocialForce", "hrvo": "HRVO"}
#: `_crowd_jit.retarget_kernel`, once a navground crowd has imported it
_retarget_kernel = None


class Crowd:
    """Pedestrians (CrowdNav-exact ORCA or a navground world) plus (optionally) a visible robot."""

    def __init__(
        self,
        model: str = "orca",
        ped_radius: float = 0.3,
        v_pref: float = 1.0,
        neighbor_dist: float = 10.0,
        max_neighbors: int = 10,
        time_horizon: float = 5.0,
        radius_inflation: float = 0.01,
        robot_visible: bool = False,
        robot_radius: float = 0.3,
    ) -> None:
        if model not in CROWD_MODELS:
            raise ValueError(f"unknown crowd model {model!r}; choose one of {list(CROWD_MODELS)}")
        self.model = model
        self.ped_radius = ped_radius
        self.v_pref = v_pref
        self.neighbor_dist = neighbor_dist
        self.max_neighbors = max_neighbors
        self.time_horizon = time_horizon
        self.radius_inflation = radius_inflation
        self.robot_visible = robot_visible
        self.robot_radius = robot_radius
        self._world: sim.World | None = None
        self._agents: list[sim.Agent] = []
        self._robot_agent: sim.Agent | None = None
        self.goals = np.zeros((0, 2))
        self.positions = np.zeros((0, 2))
        self.velocities = np.zeros((0, 2))
        self._slowed = np.zeros(0, dtype=np.bool_)
        self._target_speed = np.zeros(0)  # the speed last given to navground; NaN: v_pref
        self._index_stale = True
        self._orca: OrcaCrowd | None = None
        if model == "orca":
            self._orca = OrcaCrowd(
                radius=ped_radius,
                v_pref=v_pref,
                neighbor_dist=neighbor_dist,
                max_neighbors=max_neighbors,
                time_horizon=time_horizon,
                radius_inflation=radius_inflation,
            )
        self._robot_row = np.zeros(4)  # the visible robot (x, y, vx, vy) handed to OrcaCrowd
        self._ready = False

    # -- construction ---------------------------------------------------------------------
    def _make_behavior(self) -> core.Behavior:
        behavior = core.Behavior.make_type(_BEHAVIOR_TYPES[self.model])
        kinematics = core.kinematics.OmnidirectionalKinematics(self.v_pref, 10.0)
        behavior.kinematics = kinematics
        behavior.radius = self.ped_radius
        behavior.safety_margin = self.radius_inflation
        behavior.optimal_speed = self.v_pref
        behavior.horizon = self.neighbor_dist / 2.0  # navground's neighbour range is 2 x horizon
        # Read the agent's own twist rather than the behaviour's memory of its last command, so
        # a reset or a corridor re-entry (velocity set to zero) is seen as such.
        behavior.assume_cmd_is_actuated = False
        if self.model == "orca_navground":
            behavior.time_horizon = self.time_horizon
            behavior.static_time_horizon = self.time_horizon
            behavior.set("max_neighbors", self.max_neighbors)
        elif self.model == "hrvo":
            behavior.set("max_neighbors", self.max_neighbors)
        return behavior

    def reset(self, starts: np.ndarray, goals: np.ndarray) -> None:
        """Place pedestrians at `starts` (N, 2), at rest, heading for `goals` (N, 2)."""
        n = len(starts)
        self.goals = np.array(goals, dtype=np.float64).reshape(n, 2)
        self.positions = np.array(starts, dtype=np.float64).reshape(n, 2)
        self.velocities = np.zeros((n, 2))
        self._slowed = np.zeros(n, dtype=np.bool_)
        self._target_speed = np.full(n, math.nan)
        self._ready = True
        if self._orca is not None:
            return  # OrcaCrowd keeps no state besides these arrays
        if self._world is not None and len(self._agents) == n:
            # Same crowd size: reuse the world (building agents costs ~35 us each). Every agent
            # is put at rest with no command history, and the neighbour index is refreshed, so a
            # reused world behaves exactly as a fresh one (tested).
            for i, agent in enumerate(self._agents):
                self._rest(agent, self.positions[i])
                self._set_target(i, speed=None, new_goal=True)
            self._index_stale = True
            self._retarget_near_goal()
            return
        world = sim.World()
        world.ignore_collisions = True  # CrowdNav humans are never physically blocked
        self._agents = []
        for i in range(n):
            behavior = self._make_behavior()
            agent = sim.Agent(
                radius=self.ped_radius,
                behavior=behavior,
                kinematics=behavior.kinematics,
                state_estimations=[
                    sim.state_estimations.BoundedStateEstimation(range=self.neighbor_dist)
                ],
                id=i,
            )
            agent.position = starts[i]
            agent.velocity = (0.0, 0.0)
            world.add_agent(agent)
            self._agents.append(agent)
        self._robot_agent = None
        if self.robot_visible:
            robot = sim.Agent(radius=self.robot_radius, id=n)
            robot.ignore_collisions = True
            world.add_agent(robot)
            self._robot_agent = robot
        self._world = world
        self._index_stale = True
        self._behaviors = [agent.behavior for agent in self._agents]
        for i in range(n):
            self._set_target(i, speed=None, new_goal=True)
        self._retarget_near_goal()

    _ZERO_TWIST = core.Twist2((0.0, 0.0), 0.0, frame=core.Frame.absolute)

    def _rest(self, agent: sim.Agent, position: np.ndarray) -> None:
        """Put an agent at `position` at rest, forgetting its last command (as if new)."""
        agent.position = position
        agent.orientation = 0.0
        agent.velocity = (0.0, 0.0)
        agent.angular_speed = 0.0
        agent.last_cmd = self._ZERO_TWIST
        agent.behavior.actuated_twist = self._ZERO_TWIST

    def _set_target(self, i: int, speed: float | None, new_goal: bool = False) -> None:
        """Point pedestrian i at its goal, at `speed` (None: the preferred speed v_pref).

        The speed goes through the behaviour's `optimal_speed`, which navground's point target
        uses when the target carries no speed of its own: a float property write, where
        re-assigning a Target costs ~5 us (navground copies it).
        """
        behavior = self._behaviors[i]
        if new_goal:
            behavior.target = core.Target.Point(self.goals[i], 1e-3)
        behavior.optimal_speed = self.v_pref if speed is None else speed
        self._target_speed[i] = math.nan if speed is None else speed

    #: update a slowed pedestrian's speed only when CrowdNav's min(1, d) moved by more than this
    #: [m/s]: a pedestrian settled at its goal jiggles by millimetres every step
    SPEED_RESOLUTION = 0.01

    def _retarget_near_goal(self) -> None:
        """CrowdNav's preferred speed min(1, d): slow down the pedestrians within 1 m of goal.

        A pedestrian's speed is updated only when the wanted speed moved by more than
        `SPEED_RESOLUTION`, so the speed follows min(1, d) to within 0.01 m/s. One compiled
        call (`_crowd_jit.retarget_kernel`) picks the pedestrians to update.
        """
        global _retarget_kernel
        if _retarget_kernel is None:  # numba, imported on the first use
            from socnav_mj.crowd._crowd_jit import retarget_kernel as _retarget_kernel
        speeds = self._target_speed
        for i in _retarget_kernel(self.positions, self.goals, speeds, self._slowed, self.v_pref,
                                 self.SPEED_RESOLUTION).tolist():
            speed = speeds[i]
            self._behaviors[i].optimal_speed = self.v_pref if math.isnan(speed) else float(speed)

    # -- stepping -------------------------------------------------------------------------
    def step(
        self,
        dt: float,
        robot_position: np.ndarray | None = None,
        robot_velocity: np.ndarray | None = None,
    ) -> None:
        """Advance every pedestrian by `dt`; the robot's state matters only when visible."""
        if not self._ready:
            raise RuntimeError("Crowd.step called before Crowd.reset")
        if self._orca is not None:
            self._step_orca(dt, robot_position, robot_velocity)
            return
        if self._robot_agent is not None and robot_position is not None:
            self._robot_agent.position = robot_position
            self._robot_agent.velocity = robot_velocity
            self._index_stale = True
        if self._index_stale:
            self._refresh_index()
        self._world.update(dt)
        previous = self.positions
        if self._agents:  # navground's float32 positions, joined then widened (exact; 2x cheaper
            # than np.array of the per-agent arrays)
            self.positions = np.concatenate([a.position for a in self._agents]).reshape(
                -1, 2).astype(np.float64)
        else:
            self.positions = np.zeros((0, 2))
        # Omnidirectional navground agents move by exactly velocity * dt, so the finite
        # difference is their velocity over the step (and costs half the Python reads).
        self.velocities = (self.positions - previous) / dt
        self._retarget_near_goal()

    def _step_orca(
        self, dt: float, robot_position: np.ndarray | None, robot_velocity: np.ndarray | None
    ) -> None:
        """CrowdNav's human step: preferred velocity, one ORCA solve from the same state, and
        p += v dt, in one compiled call (`OrcaCrowd.advance`). Goals are never reassigned and
        nobody parks at the goal (CrowdNav's)."""
        robot = None
        if self.robot_visible and robot_position is not None:
            robot = self._robot_row
            robot[0], robot[1] = robot_position[0], robot_position[1]
            robot[2], robot[3] = robot_velocity[0], robot_velocity[1]
        self.positions, self.velocities = self._orca.advance(
            self.positions, self.velocities, self.goals, dt, robot, self.robot_radius)

    def _refresh_index(self) -> None:
        """Make positions written from Python visible to navground's neighbour search.

        navground refreshes its agent index only inside `update()`, so an agent moved from
        Python (a reset, a corridor re-entry, the visible robot) would be sensed at its old place
        for one step (measured: a pedestrian teleported in front of another was not seen). A
        zero-iteration `space_agents_apart` rebuilds the index without moving anyone (~0.5 us).
        """
        self._world.space_agents_apart(0.0, False, 0)
        self._index_stale = False

    def teleport(self, i: int, position: np.ndarray, goal: np.ndarray) -> None:
        """Move pedestrian `i` to `position` at rest and give it a new goal (corridor re-entry)."""
        self.positions[i] = position
        self.velocities[i] = 0.0
        self.goals[i] = goal
        if self._orca is not None:
            return  # the next step senses it there, at rest (all state is in these arrays)
        self._index_stale = True
        self._rest(self._agents[i], position)
        self._slowed[i] = False
        self._set_target(i, speed=None, new_goal=True)

    @property
    def num_pedestrians(self) -> int:
        return len(self.positions)
