"""Layout "crowdnav" reproduces CrowdNav's test cases exactly: seed 1000 + k is its test case k.

The recordings hold CrowdNav's own starts and goals for test cases 200..249 (tests/data/README.md).
Layout "batched" (the default, the v0 tasks') stays as it was: it matches only in distribution.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from socnav_mj.crowd.scenarios import generate
from socnav_mj.suite.config import TaskConfigError, apply_overrides, load_config, validate

DATA = Path(__file__).parent / "data"
CASES = {
    "circle": ("crowdnav_circle15_cases200-249.npz", 15),
    "square": ("crowdnav_square30_cases200-249.npz", 30),
}
#: CrowdNav's test cases start at seed 1000 (crowd_sim.py: counter offset 'test' = val capacity)
TEST_OFFSET = 1000


def _recorded(kind: str) -> tuple[np.lib.npyio.NpzFile, int]:
    name, n = CASES[kind]
    return np.load(DATA / name), n


@pytest.mark.parametrize("kind", sorted(CASES))
def test_crowdnav_layout_is_crowdnav_case_for_case(kind: str) -> None:
    data, n = _recorded(kind)
    assert list(data["seeds"]) == list(range(200, 250))
    for k, case in enumerate(data["seeds"]):
        sc = generate(kind, np.random.RandomState(TEST_OFFSET + int(case)), n, layout="crowdnav")
        np.testing.assert_allclose(sc.ped_starts, data["starts"][k], rtol=0, atol=1e-9,
                                   err_msg=f"{kind} case {case} starts")
        np.testing.assert_allclose(sc.ped_goals, data["goals"][k], rtol=0, atol=1e-9,
                                   err_msg=f"{kind} case {case} goals")


@pytest.mark.parametrize("kind", sorted(CASES))
def test_batched_layout_matches_in_distribution_only(kind: str) -> None:
    """The default layout is not CrowdNav's case: no layout coincides (it draws batches and
    drops the unused rest, so only the draws up to the first accepted candidate agree)."""
    data, n = _recorded(kind)
    same = 0
    for k, case in enumerate(data["seeds"]):
        rng = np.random.RandomState(TEST_OFFSET + int(case))
        default = generate(kind, rng, n)
        batched = generate(kind, np.random.RandomState(TEST_OFFSET + int(case)), n,
                           layout="batched")
        np.testing.assert_array_equal(default.ped_starts, batched.ped_starts)
        same += bool(np.abs(default.ped_starts - data["starts"][k]).max() < 1e-9)
    assert same == 0


def test_batched_layout_is_the_v0_layout() -> None:
    """Pinned first starts of the v0 layouts (seed 1000), as generated before layouts existed."""
    circle = generate("circle", np.random.RandomState(1000), 15)
    square = generate("square", np.random.RandomState(1000), 30)
    np.testing.assert_allclose(circle.ped_starts[0], V0_CIRCLE_1000, rtol=0, atol=1e-12)
    np.testing.assert_allclose(square.ped_starts[0], V0_SQUARE_1000[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(square.ped_goals[0], V0_SQUARE_1000[1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("task, kind", [("circle15", "circle"), ("square30", "square")])
def test_task_toml_with_crowdnav_layout_resets_to_crowdnav_cases(
    task: str, kind: str, tmp_path: Path
) -> None:
    """Through a task file: the shipped TOML plus `layout = "crowdnav"`, reset(seed=1000 + k)."""
    from socnav_mj._paths import TASKS_DIR
    from socnav_mj.gym import SocNavEnv

    data, _ = _recorded(kind)
    lines = (TASKS_DIR / f"{task}.toml").read_text().splitlines(keepends=True)
    lines = [line for line in lines if not line.startswith("layout =")]
    path = tmp_path / f"{task}.toml"
    path.write_text("".join(lines).replace("[scenario]\n", '[scenario]\nlayout = "crowdnav"\n', 1))
    env = SocNavEnv(task=str(path))
    try:
        assert env.config.scenario["layout"] == "crowdnav"
        for k in (0, 17, 49):
            env.reset(seed=TEST_OFFSET + int(data["seeds"][k]))
            sc = env.task.scenario
            np.testing.assert_allclose(sc.ped_starts, data["starts"][k], rtol=0, atol=1e-9)
            np.testing.assert_allclose(sc.ped_goals, data["goals"][k], rtol=0, atol=1e-9)
    finally:
        env.close()


@pytest.mark.parametrize("task, kind", [("Circle15", "circle"), ("Square30", "square")])
def test_versions_choose_the_layout(task: str, kind: str) -> None:
    """v0 keeps the batched layout bit for bit; a newer version uses CrowdNav's cases."""
    v0 = load_config(f"{task}-v0")
    assert v0.scenario.get("layout", "batched") == "batched"
    newest = load_config(task)
    if newest.version > 0:
        assert newest.scenario.get("layout") == "crowdnav"


def test_unknown_layout_is_refused() -> None:
    cfg = apply_overrides(load_config("Circle15"))
    cfg.scenario["layout"] = "crowdnav2"
    with pytest.raises(TaskConfigError, match="layout"):
        validate(cfg)
    with pytest.raises(ValueError, match="layout"):
        generate("square", np.random.RandomState(0), 3, layout="exact")


V0_CIRCLE_1000 = np.array([-2.6625559084662678, -2.837985290326649])
V0_SQUARE_1000 = np.array([[-0.5750347156220287, 4.502828643490245],
                           [4.763221996107709, 4.311434346775108]])
