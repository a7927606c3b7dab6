"""Dynamics profiles: each loads, composes, changes what it says it changes, and bad ones fail."""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "disable")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from dm_control.mujoco import Physics, wrapper  # noqa: E402

from socnav_mj.robots import HolonomicRobot, Robot, make_robot  # noqa: E402
from socnav_mj.robots.dynamics import (  # noqa: E402
    PROFILE_DIR,
    apply_profile,
    available_profiles,
    load_profile,
)
from socnav_mj.robots.mecanum import WHEELS, MecanumRover  # noqa: E402

PROFILES = (
    "nominal",
    "heavy_payload",
    "low_friction",
    "derated_motors",
    "actuation_latency",
    "hitl_base",
    "fast_solver",
)
MECANUM_ONLY = {"low_friction", "derated_motors"}


def build(robot: Robot) -> Physics:
    """Compile the robot's scene the way the task does."""
    spec = mujoco.MjSpec.from_file(str(robot.scene_path))
    robot.configure_spec(spec)
    physics = Physics.from_model(wrapper.MjModel(spec.compile()))
    robot.bind(physics)
    return physics


def forward_speed(
    robot: Robot, physics: Physics, times: list[float], command: float = 1.2
) -> list[float]:
    """Chassis-frame forward speed at `times` [s] after a step command from rest (heading pi/2)."""
    with physics.reset_context():
        robot.reset(physics, np.array([0.0, -4.0]), math.pi / 2)
    dt = physics.model.opt.timestep
    out, t, next_command = [], 0.0, 0.0
    for target in times:
        while t < target - 1e-9:
            if t >= next_command - 1e-9:  # one command per 0.25 s control step
                robot.apply_command(physics, np.array([command, 0.0]))
                next_command += 0.25
            physics.step(1)
            t += dt
        out.append(float(robot.state(physics).velocity[1]))
    return out


def robot_mass(physics: Physics) -> float:
    return float(physics.model.body_subtreemass[physics.model.name2id("robot", "body")])


def test_every_shipped_profile_is_listed() -> None:
    assert set(available_profiles()) == set(PROFILES)
    for name in PROFILES:
        assert load_profile(name)["description"]
        text = (PROFILE_DIR / f"{name}.toml").read_text()
        assert text.lstrip().startswith("#"), f"{name}.toml must explain itself in comments"


@pytest.mark.parametrize("name", PROFILES)
@pytest.mark.parametrize("robot_name", ["mecanum", "holonomic"])
def test_profile_loads_and_compiles(robot_name: str, name: str) -> None:
    if robot_name == "holonomic" and name in MECANUM_ONLY:
        with pytest.raises(ValueError, match=f"{name}.*does not apply"):
            apply_profile(make_robot(robot_name), name)
        return
    robot = apply_profile(make_robot(robot_name), name)
    assert robot.dynamics["profile"] == name
    physics = build(robot)
    physics.step(2)
    assert np.all(np.isfinite(physics.data.qpos))


def test_nominal_changes_nothing() -> None:
    base, nominal = build(MecanumRover()), build(apply_profile(MecanumRover(), "nominal"))
    for field in ("body_mass", "actuator_ctrlrange", "actuator_forcerange", "geom_friction"):
        np.testing.assert_array_equal(getattr(base.model, field), getattr(nominal.model, field))
    assert nominal.model.opt.timestep == base.model.opt.timestep


def test_heavy_payload_adds_mass_and_slows_acceleration() -> None:
    nominal, heavy = MecanumRover(), apply_profile(MecanumRover(), "heavy_payload")
    p0, p1 = build(nominal), build(heavy)
    assert robot_mass(p1) - robot_mass(p0) == pytest.approx(15.0)
    assert heavy.dynamics["added_mass"] == 15.0
    v0, v1 = forward_speed(nominal, p0, [0.05, 2.0]), forward_speed(heavy, p1, [0.05, 2.0])
    assert v1[0] < 0.8 * v0[0]  # torque-limited: 1.75x the mass accelerates slower
    assert v1[1] == pytest.approx(1.2, rel=0.05)  # but still gets there
    holo = build(apply_profile(HolonomicRobot(), "heavy_payload"))
    assert robot_mass(holo) == pytest.approx(35.0)


def test_low_friction_sets_friction_and_slips() -> None:
    nominal, slippery = MecanumRover(), apply_profile(MecanumRover(), "low_friction")
    p0, p1 = build(nominal), build(slippery)
    model = p1.model
    assert model.geom_friction[model.name2id("floor", "geom"), 0] == pytest.approx(0.3)
    rollers = [
        g for g in range(model.ngeom) if (model.id2name(g, "geom") or "").startswith("roller_")
    ]
    assert len(rollers) == 48 and np.allclose(model.geom_friction[rollers, 0], 0.3)
    v0, v1 = forward_speed(nominal, p0, [0.1]), forward_speed(slippery, p1, [0.1])
    # traction-limited: mu g = 2.9 m/s^2 gives <= 0.29 m/s after 0.1 s; nominal is motor-limited
    assert v1[0] < 0.32 < 0.5 < v0[0]
    with pytest.raises(ValueError, match="low_friction"):
        apply_profile(HolonomicRobot(), "low_friction")


def test_derated_motors_lower_limits_and_top_speed() -> None:
    nominal, derated = MecanumRover(), apply_profile(MecanumRover(), "derated_motors")
    p0, p1 = build(nominal), build(derated)
    acts = [p1.model.name2id(w, "actuator") for w in WHEELS]
    np.testing.assert_allclose(
        p1.model.actuator_ctrlrange[acts], p0.model.actuator_ctrlrange[acts] * 0.6
    )
    np.testing.assert_allclose(
        p1.model.actuator_forcerange[acts], p0.model.actuator_forcerange[acts] * 0.5
    )
    top = 15.0 * derated.rolling_radii[0]
    assert forward_speed(derated, p1, [2.5])[0] == pytest.approx(top, rel=0.03)
    assert forward_speed(nominal, p0, [2.5])[0] == pytest.approx(1.2, rel=0.03)
    with pytest.raises(ValueError, match="derated_motors.*holonomic"):
        apply_profile(HolonomicRobot(), "derated_motors")


@pytest.mark.parametrize("robot_cls", [MecanumRover, HolonomicRobot])
def test_actuation_latency_delays_the_response(robot_cls: type[Robot]) -> None:
    nominal, laggy = robot_cls(), apply_profile(robot_cls(), "actuation_latency")
    p0, p1 = build(nominal), build(laggy)
    assert np.allclose(p1.model.actuator_delay, 0.1, atol=1e-6)
    assert laggy.dynamics["actuator_delay"] == pytest.approx(0.1)
    # the task's substep count stays whole
    assert 0.25 / p1.model.opt.timestep == pytest.approx(round(0.25 / p1.model.opt.timestep))
    v0 = forward_speed(nominal, p0, [0.1, 0.35], command=0.5)
    v1 = forward_speed(laggy, p1, [0.1, 0.35], command=0.5)
    assert v0[0] > 0.25 and abs(v1[0]) < 1e-3  # nothing happens for 0.1 s ...
    assert v1[1] == pytest.approx(0.5, rel=0.1)  # ... then it catches up


def test_hitl_base_caps_speed_for_the_task() -> None:
    rover = apply_profile(MecanumRover(), "hitl_base")
    assert rover.dynamics["max_speed"] == 0.5
    physics = build(rover)
    acts = [physics.model.name2id(w, "actuator") for w in WHEELS]
    np.testing.assert_allclose(physics.model.actuator_ctrlrange[acts, 1], 13.0)
    np.testing.assert_allclose(physics.model.actuator_forcerange[acts, 1], 2.0)
    assert np.allclose(physics.model.actuator_delay, 0.05, atol=1e-6)
    # 0.5 m/s on the diagonal (the worst heading for a mecanum base) fits the wheel limit
    with physics.reset_context():
        rover.reset(physics, np.array([0.0, -4.0]), 0.0)
    command = np.array([0.5, 0.5]) / math.sqrt(2)
    for _ in range(8):
        rover.apply_command(physics, command)
        assert np.max(np.abs(physics.data.ctrl[acts])) < 13.0
        physics.step(50)
    assert np.linalg.norm(rover.state(physics).velocity) == pytest.approx(0.5, rel=0.05)
    holo = apply_profile(HolonomicRobot(), "hitl_base")
    assert holo.dynamics["max_speed"] == 0.5 and np.allclose(
        build(holo).model.actuator_delay, 0.05, atol=1e-6
    )


def test_profiles_compose() -> None:
    robot = apply_profile(MecanumRover(), "heavy_payload+low_friction")
    physics = build(robot)
    assert robot_mass(physics) == pytest.approx(35.0)
    assert physics.model.geom_friction[physics.model.name2id("floor", "geom"), 0] == pytest.approx(
        0.3
    )
    assert robot.dynamics["profile"] == "heavy_payload+low_friction"
    # payloads stack, delays add, and chaining calls equals one "+" spec
    assert robot_mass(
        build(apply_profile(MecanumRover(), "heavy_payload+heavy_payload"))
    ) == pytest.approx(50.0)
    chained = apply_profile(apply_profile(MecanumRover(), "hitl_base"), "actuation_latency")
    assert chained.dynamics["profile"] == "hitl_base+actuation_latency"
    assert chained.dynamics["actuator_delay"] == pytest.approx(0.15)
    assert np.allclose(build(chained).model.actuator_delay, 0.15, atol=1e-6)
    # through the registry, as the task builds robots
    assert make_robot("mecanum", "heavy_payload+hitl_base").dynamics["max_speed"] == 0.5


@pytest.mark.parametrize(
    "spec", ["no_such_profile", "heavy_payload+nope", "heavy_payload+", "../nominal", ""]
)
def test_bad_names_raise(spec: str) -> None:
    with pytest.raises(ValueError, match="profile"):
        apply_profile(MecanumRover(), spec)


def test_fast_solver_switches_the_scene_to_pgs_and_keeps_the_rest() -> None:
    """`fast_solver` changes MuJoCo's constraint solver only; the rover still drives on it."""
    newton, pgs = MecanumRover(), apply_profile(MecanumRover(), "fast_solver")
    base, fast = build(newton), build(pgs)
    assert base.model.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    assert fast.model.opt.solver == mujoco.mjtSolver.mjSOL_PGS
    for field in ("body_mass", "actuator_ctrlrange", "actuator_forcerange", "geom_friction"):
        np.testing.assert_array_equal(getattr(base.model, field), getattr(fast.model, field))
    assert fast.model.opt.timestep == base.model.opt.timestep
    speeds = [forward_speed(r, p, [2.0])[0] for r, p in ((newton, base), (pgs, fast))]
    assert speeds[0] == pytest.approx(speeds[1], rel=0.02) and speeds[1] > 0.9
    later = apply_profile(make_robot("mecanum", "fast_solver"), "nominal")  # nominal keeps PGS
    assert build(later).model.opt.solver == mujoco.mjtSolver.mjSOL_PGS


def test_an_unknown_solver_is_refused(tmp_path: Path) -> None:
    (tmp_path / "sor.toml").write_text('[model]\nsolver = "SOR"\n')
    with pytest.raises(ValueError, match=r"sor.*'SOR'.*solver.*\['CG', 'Newton', 'PGS'\]"):
        apply_profile(MecanumRover(), "sor", directory=tmp_path)


def test_broken_or_unknown_keys_raise(tmp_path: Path) -> None:
    shutil.copy(PROFILE_DIR / "nominal.toml", tmp_path / "nominal.toml")
    (tmp_path / "broken.toml").write_text("[model\nadded_mass = 1\n")
    (tmp_path / "typo.toml").write_text("[model]\nadded_mas = 1.0\n")
    (tmp_path / "negative.toml").write_text("[motors]\ntorque_scale = -1.0\n")
    (tmp_path / "stray.toml").write_text("[engine]\nx = 1\n")
    with pytest.raises(ValueError, match="broken.*not valid TOML"):
        apply_profile(MecanumRover(), "broken", directory=tmp_path)
    with pytest.raises(ValueError, match="typo.*added_mas"):
        apply_profile(MecanumRover(), "typo", directory=tmp_path)
    with pytest.raises(ValueError, match="negative.*torque_scale"):
        apply_profile(MecanumRover(), "negative", directory=tmp_path)
    with pytest.raises(ValueError, match="stray.*engine"):
        apply_profile(MecanumRover(), "stray", directory=tmp_path)
    assert (
        apply_profile(MecanumRover(), "nominal", directory=tmp_path).dynamics["profile"]
        == "nominal"
    )
