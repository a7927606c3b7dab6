"""Every command that takes a task resolves any spelling through `load_config` and records one
canonical name, so 'Circle15', 'circle15', 'Circle15-vN' and 'socnav_mj/Circle15-vN' (N its newest
version) are the same task and the same run; an older version ('Circle15-v0' when v1 exists)
is its own, also in any spelling."""

from __future__ import annotations

import json
from collections.abc import Callable

import pytest

from socnav_mj.suite.config import task_entries
from socnav_mj.tasknames import canonical_task

NEWEST = task_entries()["Circle15"][1]
SPELLINGS = ["Circle15", "circle15", f"Circle15-v{NEWEST}", f"socnav_mj/Circle15-v{NEWEST}",
             f"CIRCLE15-v{NEWEST}"]
V0_SPELLINGS = ["Circle15-v0", "circle15-v0", "socnav_mj/Circle15-v0"]


def _evaluate(task: str) -> tuple[str, float]:
    import contextlib
    import io

    from socnav_mj.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["evaluate", "--task", task, "--policy", "straight", "--robot", "holonomic",
                     "--seeds", "1000", "--json", "--no-progress"]) == 0
    out = json.loads(buf.getvalue())
    return out["task"], out["return"]


def _env(task: str) -> str:
    """render and bench env hand the string to SocNavEnv, i.e. to load_config."""
    from socnav_mj.gym import SocNavEnv

    env = SocNavEnv(task=task, robot="holonomic")
    try:
        return env.config.env_id
    finally:
        env.close()


def _pretrain(task: str) -> str:
    from socnav_mj.pipeline.pretrain import RunSpec

    return RunSpec(algo="sac", task=task).task


def _collect(task: str) -> str:
    from socnav_mj.pipeline.collect import CollectSpec

    return CollectSpec(task=task).task


def _adapt(task: str) -> str:
    from socnav_mj.pipeline.adapt import AdaptSettings

    return AdaptSettings(task=task).identity()["task"]


def _build_base(task: str) -> str:
    """build-base passes its task to pretrain and collect and records normalize_task of it."""
    from socnav_mj.pipeline import build_base

    return build_base.normalize_task(task)


def _compare(task: str) -> str:
    from socnav_mj.pipeline.compare import canonical_tasks, validate

    tasks = canonical_tasks([task])
    validate(["dsrl"], tasks, "holonomic", None, [], check_configs=False)
    return tasks[0]


COMMANDS: dict[str, Callable[[str], object]] = {
    "evaluate": _evaluate, "render/bench env": _env, "pretrain": _pretrain, "collect": _collect,
    "adapt": _adapt, "build-base": _build_base, "compare": _compare,
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_spelling_is_one_task_and_one_run(command: str) -> None:
    if command in ("pretrain", "adapt", "build-base"):
        pytest.importorskip("torch")
    resolved = {spelling: COMMANDS[command](spelling) for spelling in SPELLINGS}
    assert len(set(resolved.values())) == 1, resolved


@pytest.mark.parametrize("command", ["evaluate", "render/bench env", "collect"])
def test_older_version_in_any_spelling_is_its_own_task(command: str) -> None:
    resolved = {spelling: COMMANDS[command](spelling) for spelling in V0_SPELLINGS}
    assert len(set(resolved.values())) == 1, resolved
    if NEWEST > 0:
        assert set(resolved.values()) != {COMMANDS[command]("Circle15")}


def test_canonical_names() -> None:
    assert {canonical_task(s) for s in SPELLINGS} == {f"Circle15-v{NEWEST}"}
    assert canonical_task("circle15-v0") == "Circle15-v0"
    with pytest.raises(ValueError, match="unknown task 'Circle99'"):
        canonical_task("Circle99")


def test_records_without_a_version_mean_v0() -> None:
    """A run recorded before task versions named the bare task: it resumes on v0, never on v1."""
    from socnav_mj.pipeline.common import ConfigMismatchError
    from socnav_mj.pipeline.pretrain import check_same_run
    from socnav_mj.tasknames import recorded_task

    assert recorded_task("Circle15") == "Circle15-v0"
    assert recorded_task("Circle15-v1") == "Circle15-v1"
    old = {"algo": "qsm", "task": "Square30", "robot": "holonomic", "seed": 0}
    check_same_run(old, {**old, "task": canonical_task("Square30-v0")}, "old run")
    if NEWEST > 0:
        with pytest.raises(ConfigMismatchError, match="task"):
            check_same_run(old, {**old, "task": canonical_task("Square30")}, "old run")
