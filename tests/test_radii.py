"""The robot and pedestrian radii flow from the task into every spacing and distance rule."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from socnav_mj.crowd.pedestrians import Crowd
from socnav_mj.gym import SocNavEnv
from socnav_mj.policies import make_policy

ROBOT_RADIUS, PED_RADIUS, DISCOMFORT = 0.5, 0.4, 0.2
SPACING = PED_RADIUS + max(PED_RADIUS, ROBOT_RADIUS) + DISCOMFORT  # 1.1 m (0.8 m at 0.3 / 0.3)


def _task(folder: Path, kind: str, scenario: str) -> Path:
    path = folder / f"wide_{kind}.toml"
    path.write_text(textwrap.dedent(f"""\
        name = "Wide{kind.title()}"

        [scenario]
        kind = "{kind}"
        {scenario}

        [crowd]
        model = "orca"
        pedestrian_radius = {PED_RADIUS}

        [robot]
        name = "holonomic"
        radius = {ROBOT_RADIUS}

        [reward]
        discomfort_distance = {DISCOMFORT}

        [time]
        control_dt = 0.25
        time_limit = 30.0
        """))
    return path


@pytest.fixture
def circle(tmp_path) -> SocNavEnv:
    env = SocNavEnv(str(_task(tmp_path, "circle", "num_pedestrians = 10\nradius = 6.0")))
    yield env
    env.close()


def test_generator_spacing_uses_the_task_radii(circle):
    assert circle.task.spacing == pytest.approx(SPACING)
    closest = np.inf
    for seed in range(30):
        circle.reset(seed=seed)
        sc = circle.task.scenario
        everyone = np.vstack([sc.robot_start, sc.robot_goal, sc.ped_starts])
        d = np.linalg.norm(everyone[:, None] - everyone[None], axis=-1)
        d[np.diag_indices(len(everyone))] = np.inf
        closest = min(closest, float(d.min()))
    # With CrowdNav's 0.3 m radii (0.8 m spacing) 30 layouts of 10 pedestrians always hold a
    # pair closer than 1.1 m; with the task's radii none may.
    assert closest >= SPACING


def test_collision_distance_is_the_sum_of_the_task_radii(circle):
    circle.reset(seed=0)
    task = circle.task
    robot = task.robot_state.position
    # A pedestrian parked 0.85 m from the robot: clear of 0.3 + 0.3, inside 0.5 + 0.4.
    for i in range(task.num_pedestrians):
        spot = robot + np.array([0.85, 0.0]) if i == 0 else np.array([-8.0 + i, 8.0])
        task.crowd.teleport(i, spot, spot)
    _, reward, terminated, _, info = circle.step(np.zeros(2, dtype=np.float32))
    assert info["min_clearance"] == pytest.approx(0.85 - (ROBOT_RADIUS + PED_RADIUS), abs=0.02)
    assert info["collision"] and terminated and reward == pytest.approx(-0.25)


def test_crowd_and_rendering_use_the_pedestrian_radius(circle):
    circle.reset(seed=0)
    crowd = circle.task.crowd
    assert crowd.ped_radius == PED_RADIUS and crowd.robot_radius == ROBOT_RADIUS
    assert crowd.model == "orca" and crowd._orca.radius == pytest.approx(PED_RADIUS)
    assert crowd._orca.rvo_radius == pytest.approx(PED_RADIUS + 0.01)  # CrowdNav's inflation
    navground = Crowd(model="orca_navground", ped_radius=PED_RADIUS)
    navground.reset(np.zeros((1, 2)), np.ones((1, 2)))
    assert navground._agents[0].radius == pytest.approx(PED_RADIUS)
    model = circle.physics.model
    assert model.geom_size[model.name2id("pedestrian_0", "geom"), 0] == pytest.approx(PED_RADIUS)


@pytest.mark.parametrize("name", ["orca", "orca_il"])
def test_orca_policy_uses_the_task_radii(circle, name):
    policy = make_policy(name, circle)
    assert policy.behavior.radius == pytest.approx(ROBOT_RADIUS)
    assert policy.ped_radius == pytest.approx(PED_RADIUS + 0.01)  # CrowdNav's rvo2 inflation


def test_corridor_reentry_gap_uses_the_task_radii(tmp_path):
    flow = "num_pedestrians = 4\n[scenario.flow]\nhalf_length = 7.0"
    env = SocNavEnv(str(_task(tmp_path, "corridor", flow)))
    assert env.task.flow.min_gap == pytest.approx(SPACING)
    env.reset(seed=0)
    starts = env.task.scenario.ped_starts
    d = np.linalg.norm(starts[:, None] - starts[None], axis=-1)
    assert d[np.triu_indices(len(starts), 1)].min() >= SPACING
    env.close()
