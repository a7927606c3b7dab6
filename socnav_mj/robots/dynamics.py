"""Dynamics profiles: named, composable changes to a robot's physics (assets/dynamics/*.toml).

A profile spec is one name or several joined by ``+`` (``"heavy_payload+low_friction"``); the
profiles apply left to right. Each profile edits the `mujoco.MjSpec` before compilation
(through the robot's `configure_spec`) and/or sets fields of `robot.dynamics` that the task
reads (``max_speed``). Edits compose the way the physics does:

- ``[model] added_mass`` / ``added_inertia``: add to the root body ``robot`` (payloads stack);
- ``[model] actuator_delay``: adds to the pure delay of every robot actuator (delays in series);
  if the delay is not a whole number of physics steps the timestep is divided until it is;
- ``[model] solver``: MuJoCo's constraint solver for the scene, "Newton" (the scenes' default),
  "CG" or "PGS" (later profile wins);
- ``[motors] torque_scale`` / ``speed_scale``: multiply the wheel actuators' forcerange /
  ctrlrange; ``torque_limit`` / ``speed_limit`` set them to +-value first (later profile wins);
- ``[contact] friction``: sets the sliding friction of the floor and of the robot's contact
  geoms (MuJoCo takes the larger of the two geoms', so both must change; later profile wins);
- ``[dynamics]``: copied into `robot.dynamics` (later profile wins).

``[motors]`` and ``[contact]`` only make sense for a robot with wheel motors and wheel contacts
(the mecanum rover); asking for them on another robot raises ValueError. A table named after a
robot (``[mecanum.motors]``) applies only to that robot and is skipped for the others.

Latency is MuJoCo's own actuator delay (``delay``/``nsample``, a ring buffer of past controls in
`mjData.history`), so it costs no Python per substep and resets with `mj_resetData`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco

from socnav_mj._paths import ASSETS_DIR
from socnav_mj.robots.base import Robot

#: Where the profile TOMLs live.
PROFILE_DIR: Path = ASSETS_DIR / "dynamics"

_SECTIONS: dict[str, set[str]] = {
    "model": {"added_mass", "added_inertia", "actuator_delay", "solver"},
    "motors": {"torque_scale", "speed_scale", "speed_limit", "torque_limit"},
    "contact": {"friction"},
}
_TOP_LEVEL = {"description", "dynamics", *_SECTIONS}
#: ``[model] solver`` values: MuJoCo's constraint solvers
SOLVERS = {"Newton": mujoco.mjtSolver.mjSOL_NEWTON, "CG": mujoco.mjtSolver.mjSOL_CG,
           "PGS": mujoco.mjtSolver.mjSOL_PGS}


def available_profiles(directory: Path | None = None) -> list[str]:
    """Names of the profiles found in `directory` (default `PROFILE_DIR`)."""
    return sorted(p.stem for p in (directory or PROFILE_DIR).glob("*.toml"))


def load_profile(name: str, directory: Path | None = None) -> dict[str, Any]:
    """Read and validate one profile TOML; raise ValueError naming the profile on any problem."""
    directory = directory or PROFILE_DIR
    path = directory / f"{name}.toml"
    if not name or not name.replace("_", "").isalnum() or not path.is_file():
        raise ValueError(
            f"unknown dynamics profile {name!r}; available: {available_profiles(directory)}"
        )
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"dynamics profile {name!r} ({path}) is not valid TOML: {err}") from err
    _validate(name, data)
    return data


def _validate(name: str, data: dict[str, Any]) -> None:
    """Check the layout and value types, so a typo fails loudly instead of doing nothing."""

    def check_section(where: str, section: str, table: Any) -> None:
        if not isinstance(table, dict):
            raise ValueError(f"dynamics profile {name!r}: [{where}] must be a table")
        if section == "dynamics":
            return
        unknown = set(table) - _SECTIONS[section]
        if unknown:
            raise ValueError(
                f"dynamics profile {name!r}: unknown key(s) {sorted(unknown)} in [{where}]; "
                f"allowed: {sorted(_SECTIONS[section])}"
            )
        for key, value in table.items():
            if key == "solver":
                if value not in SOLVERS:
                    raise ValueError(
                        f"dynamics profile {name!r}: bad value {value!r} for [{where}] solver; "
                        f"choose one of {sorted(SOLVERS)}"
                    )
                continue
            if key == "added_inertia":
                ok = (
                    isinstance(value, list)
                    and len(value) == 3
                    and all(isinstance(v, int | float) for v in value)
                )
            else:
                ok = isinstance(value, int | float) and not isinstance(value, bool)
                ok = ok and (value >= 0 if key in ("added_mass", "actuator_delay") else value > 0)
            if not ok:
                raise ValueError(
                    f"dynamics profile {name!r}: bad value {value!r} for [{where}] {key}"
                )

    from socnav_mj.robots import ROBOTS  # late import: the registry imports this module's users

    for key, value in data.items():
        if key == "description":
            continue
        if key in _TOP_LEVEL:
            check_section(key, key, value)
        elif key in ROBOTS and isinstance(value, dict):
            for section, table in value.items():
                if section not in _TOP_LEVEL or section == "description":
                    raise ValueError(f"dynamics profile {name!r}: unknown table [{key}.{section}]")
                check_section(f"{key}.{section}", section, table)
        else:
            raise ValueError(
                f"dynamics profile {name!r}: unknown table or key {key!r}; allowed: "
                f"{sorted(_TOP_LEVEL)} or a robot name {sorted(ROBOTS)}"
            )


@dataclass
class ProfileEffect:
    """The combined effect of a chain of profiles on one robot."""

    names: list[str] = field(default_factory=list)
    added_mass: float = 0.0
    added_inertia: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    actuator_delay: float = 0.0
    torque_scale: float = 1.0
    speed_scale: float = 1.0
    speed_limit: float | None = None
    torque_limit: float | None = None
    friction: float | None = None
    solver: str | None = None
    dynamics: dict[str, Any] = field(default_factory=dict)

    def add(self, robot: Robot, name: str, data: dict[str, Any]) -> None:
        """Fold one profile in: the generic tables, then the robot's own tables."""
        self.names.append(name)
        tables = [data, data.get(robot.name, {})]
        for table in tables:
            if ("motors" in table) and not tuple(getattr(robot, "wheel_actuators", ())):
                raise ValueError(
                    f"dynamics profile {name!r} changes wheel motors, but robot {robot.name!r} "
                    "has none (it does not apply to this robot)"
                )
            if ("contact" in table) and not getattr(robot, "contact_geom_prefix", ""):
                raise ValueError(
                    f"dynamics profile {name!r} changes wheel-floor contact, but robot "
                    f"{robot.name!r} has no contacts (it does not apply to this robot)"
                )
            model = table.get("model", {})
            self.added_mass += float(model.get("added_mass", 0.0))
            for i, v in enumerate(model.get("added_inertia", (0.0, 0.0, 0.0))):
                self.added_inertia[i] += float(v)
            self.actuator_delay += float(model.get("actuator_delay", 0.0))
            if "solver" in model:
                self.solver = str(model["solver"])
            motors = table.get("motors", {})
            if "speed_limit" in motors:
                self.speed_limit = float(motors["speed_limit"])
            if "torque_limit" in motors:
                self.torque_limit = float(motors["torque_limit"])
            self.torque_scale *= float(motors.get("torque_scale", 1.0))
            self.speed_scale *= float(motors.get("speed_scale", 1.0))
            if "friction" in table.get("contact", {}):
                self.friction = float(table["contact"]["friction"])
            self.dynamics.update(table.get("dynamics", {}))

    def summary(self) -> dict[str, Any]:
        """The fields recorded in `robot.dynamics` (what was changed, for logs and tasks)."""
        out: dict[str, Any] = {"profile": "+".join(self.names)}
        if self.added_mass:
            out["added_mass"] = self.added_mass
        if self.actuator_delay:
            out["actuator_delay"] = round(self.actuator_delay, 9)
        if self.friction is not None:
            out["friction"] = self.friction
        if self.solver is not None:
            out["solver"] = self.solver
        if self.torque_scale != 1.0:
            out["motor_torque_scale"] = self.torque_scale
        if self.speed_scale != 1.0:
            out["motor_speed_scale"] = self.speed_scale
        if self.speed_limit is not None:
            out["motor_speed_limit"] = self.speed_limit
        if self.torque_limit is not None:
            out["motor_torque_limit"] = self.torque_limit
        out.update(self.dynamics)
        return out

    def edit(self, robot: Robot, spec: mujoco.MjSpec) -> None:
        """Apply the physical changes to an MjSpec (before compile)."""
        body = spec.body("robot")
        if body is None:
            raise ValueError(f"robot {robot.name!r}: scene has no body named 'robot'")
        if self.added_mass or any(self.added_inertia):
            if not body.explicitinertial:
                raise ValueError(f"robot {robot.name!r}: body 'robot' needs an explicit <inertial>")
            body.mass = body.mass + self.added_mass
            body.inertia = [a + b for a, b in zip(body.inertia, self.added_inertia, strict=True)]
        if self.actuator_delay:
            _refine_timestep(spec, self.actuator_delay)
            dt = spec.option.timestep
            joints = {j.name for j in body.find_all(mujoco.mjtObj.mjOBJ_JOINT)}
            for actuator in spec.actuators:
                if actuator.target in joints:
                    delay = actuator.delay + self.actuator_delay
                    # 10 ns short, so float round-off in mjData.time never costs a whole step
                    actuator.delay = delay - _DELAY_EPS
                    # the ring buffer must span the delay, or MuJoCo silently shortens it
                    actuator.nsample = max(actuator.nsample, math.ceil(delay / dt - 1e-6) + 2)
        if self.solver is not None:
            spec.option.solver = SOLVERS[self.solver]
        if self.friction is not None:
            prefix = robot.contact_geom_prefix
            floor = spec.geom("floor")
            if floor is not None:
                floor.friction = [self.friction, *floor.friction[1:]]
            for geom in spec.geoms:
                if geom.name.startswith(prefix):
                    geom.friction = [self.friction, *geom.friction[1:]]
        motors = (self.speed_limit, self.torque_limit, self.torque_scale, self.speed_scale)
        if motors != (None, None, 1.0, 1.0):
            for name in robot.wheel_actuators:
                actuator = spec.actuator(name)
                if self.speed_limit is not None:
                    actuator.ctrlrange = [-self.speed_limit, self.speed_limit]
                if self.torque_limit is not None:
                    actuator.forcerange = [-self.torque_limit, self.torque_limit]
                actuator.ctrlrange = [v * self.speed_scale for v in actuator.ctrlrange]
                actuator.forcerange = [v * self.torque_scale for v in actuator.forcerange]


_DELAY_EPS = 1e-8


def _refine_timestep(spec: mujoco.MjSpec, delay: float, max_split: int = 50) -> None:
    """Divide the timestep by the smallest k that makes `delay` a whole number of steps.

    MuJoCo's actuator delay acts in whole physics steps (a control written at t is first used
    by the step that starts at or after t + delay). A scene with one coarse step per control
    step (the holonomic disc: 0.25 s) would turn 0.1 s into 0.25 s, so its step is refined
    (0.25 -> 0.05 s); the new step still divides the old one, hence the control step too.
    """
    dt = spec.option.timestep
    for k in range(1, max_split + 1):
        steps = delay / (dt / k)
        if abs(steps - round(steps)) < 1e-6 and round(steps) >= 1:
            spec.option.timestep = dt / k
            return
    raise ValueError(f"actuator delay {delay} s is not a multiple of timestep {dt} s / k, k <= 50")


def parse_spec(spec: str) -> list[str]:
    """Split ``"a+b"`` into profile names; ``nominal`` is the identity and is kept for the record."""
    names = [part.strip() for part in spec.split("+")]
    if not spec.strip() or any(not n for n in names):
        raise ValueError(f"bad dynamics profile spec {spec!r}: expected 'name' or 'name+name'")
    return names


def combine(robot: Robot, names: list[str], directory: Path | None = None) -> ProfileEffect:
    """Load and fold the named profiles for `robot` (raises ValueError on any problem)."""
    effect = ProfileEffect()
    for name in names:
        effect.add(robot, name, load_profile(name, directory))
    return effect


def apply_profile(robot: Robot, spec: str, directory: Path | None = None) -> Robot:
    """Apply a dynamics profile spec to `robot` in place and return it.

    The MjSpec edits run inside `robot.configure_spec` (wrapped on the instance, so the Robot
    classes need no knowledge of profiles) and `robot.dynamics` records what changed. Applying
    twice composes: ``apply_profile(apply_profile(r, "a"), "b")`` equals ``apply_profile(r, "a+b")``.
    """
    previous = robot.dynamics.get("profile")
    names = (parse_spec(previous) if previous else []) + parse_spec(spec)
    effect = combine(robot, names, directory)
    base = type(robot).configure_spec

    def configure_spec(mj_spec: mujoco.MjSpec) -> None:
        base(robot, mj_spec)
        effect.edit(robot, mj_spec)

    robot.configure_spec = configure_spec  # type: ignore[method-assign]
    robot.dynamics.update(effect.summary())
    return robot
