"""The `socnav-mj` command line: human output, --json, and clear errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from socnav_mj.cli import main


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "socnav_mj.cli", *args], capture_output=True,
                          text=True, timeout=300, check=False)


def test_evaluate_json_counts_add_up():
    proc = _run("evaluate", "--task", "Circle15", "--policy", "orca", "--robot", "holonomic",
                "--episodes", "8", "--json", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["episodes"] == 8 and out["seeds"] == [1000, 1007]
    assert out["success_rate"] + out["collision_rate"] + out["timeout_rate"] == pytest.approx(1.0)


def test_evaluate_is_reproducible(capsys):
    args = ["evaluate", "--task", "Corridor5KeepLeft", "--policy", "straight", "orca", "--robot",
            "holonomic", "--episodes", "5", "--json", "--no-progress"]
    assert main(args) == 0
    first = json.loads(capsys.readouterr().out)
    assert main(args) == 0
    second = json.loads(capsys.readouterr().out)
    for name in ("straight", "orca"):
        a, b = first["policies"][name], second["policies"][name]
        a.pop("wall_s"), b.pop("wall_s")
        assert a == b


def test_human_table(capsys):
    assert main(["evaluate", "--task", "Corridor5", "--policy", "straight", "--robot", "holonomic",
                 "--episodes", "2", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "success_rate" in text and "straight" in text


def test_bench_env_json():
    proc = _run("bench", "env", "--task", "Circle15", "--robot", "holonomic", "--steps", "300",
                "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["env_steps_per_s"] > 0 and out["pedestrians"] == 15


@pytest.mark.parametrize(
    "args, message",
    [
        (["evaluate", "--task", "Nowhere"], "unknown task 'Nowhere'"),
        (["evaluate", "--task", "Circle15", "--policy", "teleport"], "unknown policy 'teleport'"),
        (["evaluate", "--task", "Circle15", "--episodes", "9999"], "episodes must be in 1..1000"),
        (["evaluate", "--task", "Circle15", "--robot", "tank"], "unknown robot 'tank'"),
    ],
)
def test_errors_are_named(args, message, capsys):
    assert main(args) == 2
    assert message in capsys.readouterr().err


_ADAPT = ["adapt", "--task", "Circle15", "--out", "never_created"]
_DISTILL = ["distill", "--data", "none", "--out", "never_created", "--steps", "10"]


@pytest.mark.parametrize(
    "args, flag, allowed",
    [
        ([*_ADAPT, "--threads", "0"], "--threads", "must be an integer >= 1, got '0'"),
        ([*_ADAPT, "--episodes", "0"], "--episodes", "must be an integer >= 1, got '0'"),
        ([*_ADAPT, "--seeds", "0", "0"], "--seeds", "values must be distinct, got [0, 0]"),
        ([*_ADAPT, "--seeds", "-1"], "--seeds", "must be an integer >= 0, got '-1'"),
        ([*_ADAPT, "--window", "0"], "--window", "must be an integer >= 1"),
        ([*_ADAPT, "--traj-window", "-2"], "--traj-window", "must be an integer >= 0"),
        ([*_ADAPT, "--checkpoint-every", "0"], "--checkpoint-every", "must be a number > 0"),
        (["pretrain", "--algo", "sac", "--out", "x", "--steps", "-5"], "--steps", ">= 1, got '-5'"),
        (["pretrain", "--algo", "sac", "--out", "x", "--steps", "9", "--seed", "-1"], "--seed", ">= 0"),
        (["pretrain", "--algo", "sac", "--out", "x", "--steps", "ten"], "--steps", "expected an integer"),
        (["collect", "--expert", "e.pt", "--out", "d", "--episodes", "0"], "--episodes", ">= 1"),
        (["collect", "--expert", "e.pt", "--out", "d", "--episodes", "5", "--envs", "0"], "--envs",
         ">= 1"),
        ([*_DISTILL[:-1], "0"], "--steps", ">= 1"),
        ([*_DISTILL, "--batch", "0"], "--batch", ">= 1"),
        ([*_DISTILL, "--lr", "nan"], "--lr", "expected a finite number"),
        ([*_DISTILL, "--val-fraction", "0.7"], "--val-fraction", "must be in [0, 0.5), got '0.7'"),
        ([*_DISTILL, "--threads", "0"], "--threads", ">= 1"),
        ([*_DISTILL, "--run-dir", "r"], "--run-dir", "--run-dir is gone: --out DIR is the run folder"),
        (["build-base", "--algo", "qsm", "--out", "b", "--seeds", "1", "1"], "--seeds", "distinct"),
        (["build-base", "--algo", "qsm", "--out", "b", "--envs", "0"], "--envs", ">= 1"),
        (["evaluate", "--episodes", "0"], "--episodes", ">= 1"),
        (["bench", "env", "--steps", "0"], "--steps", ">= 1"),
        (["render", "--size", "0"], "--size", ">= 1"),
    ],
)
def test_bad_flag_values_are_one_line_errors(args, flag, allowed, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        main(args)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"error: argument {flag}" in err and allowed in err and "Traceback" not in err, err
    assert not any(tmp_path.iterdir())  # refused before anything was written
