"""`socnav-mj compare --backend ray`: a tiny grid on a local 2-CPU Ray equals the local backend's,
resumes a partial run, retries a killed one; the pieces a Ray task uses; the missing-extra error."""

from __future__ import annotations

import csv
import json
import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
from run_checks import TIMING

from socnav_mj.cli import main as cli_main
from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy
from socnav_mj.nets import GraphEncoder
from socnav_mj.pipeline import adapt as adapt_mod
from socnav_mj.pipeline import compare as cmp
from socnav_mj.pipeline.adapt import AdaptSettings, adapt_seed
from socnav_mj.pipeline.common import RunDirError
from socnav_mj.pipeline.run_folder import RunFolder
from socnav_mj.tasknames import canonical_task

TASK = canonical_task("Corridor5KeepRight")  # the recorded, versioned name the folders carry

# as tests/test_compare.py's toy runs; 2 episodes of the toy base take ~40 steps: ~20 updates
TINY = {"learning_starts": 20, "batch_size": 16, "hidden": [16, 16], "embed_dim": 8}
METHODS = ("dsrl", "residual")
SETS = [x for m in METHODS for k, v in TINY.items() for x in ("--set", f"{m}.{k}={v}".replace(" ", ""))]


def tiny_base(path: Path) -> None:
    """The toy base of tests/test_compare.py (seconds per run instead of the shipped base's minutes)."""
    torch.manual_seed(0)
    enc = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 8, "heads": 2, "num_layers": 1}
    DiffusionPolicy(GraphEncoder(**enc), 16, DiffusionConfig(hidden_dim=32), encoder_config=enc).save(path)


@pytest.fixture(scope="module")
def local_ray() -> Iterator[Any]:
    """A 2-CPU Ray for this module; compare joins it (and leaves it up), the fixture shuts it down."""
    ray = pytest.importorskip("ray")
    assert not ray.is_initialized()
    ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()


def rows(path: Path, drop: set[str] = frozenset()) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def kill_first_attempt(log: Path, killed: list[int], timeout_s: float = 180.0) -> threading.Thread:
    """SIGKILL the first process that `log` names (`# pid N ...`), as a preempted node would."""

    def watch() -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = re.search(r"^# pid (\d+) ", log.read_text(), re.M) if log.exists() else None
            if m:
                os.kill(int(m.group(1)), signal.SIGKILL)
                killed.append(int(m.group(1)))
                return
            time.sleep(0.02)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


# ---------------------------------------------------------------------------------------------------------
# the grid on Ray
# ---------------------------------------------------------------------------------------------------------
def test_ray_grid_equals_the_local_one_resumes_and_retries(
        tmp_path: Path, local_ray: Any, capsys: pytest.CaptureFixture[str]) -> None:
    """The grid dsrl, residual x seeds 0, 1 x 2 episodes, in the same state for both backends:
    dsrl/seed_0 and residual/seed_1 finished, dsrl/seed_1 checkpointed after its first episode with a
    second row logged after it, residual/seed_0 missing. Both backends run the last two (Ray kills
    residual/seed_0's first attempt) and must write the same runs and the same analysis."""
    base = tmp_path / "base.pt"
    tiny_base(base)
    made = tmp_path / "made"  # the grid's starting state, made in this process (no start-up cost)

    def settings(method: str) -> AdaptSettings:
        return AdaptSettings(task=TASK, method=method, base=str(base), robot="holonomic", episodes=2,
                             overrides=dict(TINY), checkpoint_every=1, traj_window=2)

    for method, seed in (("dsrl", 0), ("residual", 1)):
        adapt_seed(settings(method), seed, made / method / TASK / f"seed_{seed}", progress=False)
    with pytest.raises(adapt_mod._SimulatedCrash):
        adapt_seed(settings("dsrl"), 1, made / "dsrl" / TASK / "seed_1", progress=False, crash_after=2)
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    for root in (local, on_ray):
        shutil.copytree(made, root)
    partial = on_ray / "dsrl" / TASK / "seed_1"
    assert cmp.run_state(partial, 2) == "resume" and len(rows(partial / "episodes.csv")) == 2
    checkpointed = (partial / "episodes.csv").read_text().splitlines(keepends=True)[:2]  # header, ep 0

    argv = ["compare", "--methods", *METHODS, "--tasks", TASK, "--seeds", "0", "1", "--episodes", "2",
            "--window", "2", "--robot", "holonomic", "--base", str(base), "--json", *SETS]
    assert cli_main([*argv, "--out", str(local), "--jobs", "2", "--no-progress"]) == 0
    assert len(json.loads(capsys.readouterr().out)["finished"]) == 2

    killed: list[int] = []
    watcher = kill_first_attempt(on_ray / "residual" / TASK / "seed_0.log", killed)
    rc = cli_main([*argv, "--out", str(on_ray), "--backend", "ray", "--max-retries", "2"])
    watcher.join(timeout=5)
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert rc == 0, captured.err
    assert sorted(e["run"] for e in result["skipped"]) == [f"dsrl/{TASK}/seed_0",
                                                           f"residual/{TASK}/seed_1"]
    finished = {e["run"]: e for e in result["finished"]}
    assert sorted(finished) == [f"dsrl/{TASK}/seed_1", f"residual/{TASK}/seed_0"]
    assert result["failed"] == [] and result["orphans"] == []
    # the progress bar counts runs and episodes, as the local backend's: 2 runs, 4 episodes
    assert "compare 2/2 runs" in captured.err and "4/4" in captured.err

    # killed once, retried by Ray, finished by the second attempt
    assert len(killed) == 1
    retried = finished[f"residual/{TASK}/seed_0"]
    assert retried["attempts"] == 2 and retried["rc"] == 0
    pids = [int(p) for p in re.findall(r"^# pid (\d+) ", (on_ray / "residual" / TASK / "seed_0.log")
                                      .read_text(), re.M)]
    assert len(pids) == 2 and pids[0] == killed[0] != pids[1]

    # the partial run was resumed, not restarted: --resume, and its checkpointed row kept byte for byte
    # (its timing columns would differ on a fresh start)
    log = (on_ray / "dsrl" / TASK / "seed_1.log").read_text()
    assert "--resume" in log.splitlines()[0] and finished[f"dsrl/{TASK}/seed_1"]["resumed"]
    assert (partial / "episodes.csv").read_text().splitlines(keepends=True)[:2] == checkpointed
    assert [r["episode"] for r in rows(partial / "episodes.csv")] == ["0", "1"]

    # the same runs, so the same analysis, as the local backend gives (runs that learned: updates)
    assert int(rows(on_ray / "residual" / TASK / "seed_0" / "episodes.csv")[-1]["updates"]) > 0
    assert "--resume" in (local / "dsrl" / TASK / "seed_1.log").read_text().splitlines()[0]
    for method in METHODS:
        for seed in (0, 1):
            a, b = (root / method / TASK / f"seed_{seed}" for root in (local, on_ray))
            assert cmp.run_state(b, 2) == "finished"
            assert rows(b / "episodes.csv", TIMING) == rows(a / "episodes.csv", TIMING), (method, seed)
            assert (b / "base_episodes.csv").read_bytes() == (a / "base_episodes.csv").read_bytes()
    for name in ("summary.json", "summary.md", "orderings.json", "orderings.md"):  # all but run_dir
        got, want = ((root / name).read_text().replace(str(root), "OUT") for root in (on_ray, local))
        assert got == want, name
    assert (on_ray / "per_eval_sim.png").is_file()
    assert not list(on_ray.glob(".compare_ray_*"))  # the shared-filesystem marker is cleaned up


# ---------------------------------------------------------------------------------------------------------
# the pieces, without Ray
# ---------------------------------------------------------------------------------------------------------
def test_without_ray_the_backend_fails_at_once_naming_the_extra(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    out = tmp_path / "grid"
    rc = cli_main(["compare", "--methods", "dsrl", "--tasks", TASK, "--episodes", "2",
                   "--out", str(out), "--backend", "ray"])
    err = capsys.readouterr().err
    assert rc == 2 and "pip install 'socnav_mj[ray]'" in err and "--backend ray" in err
    assert len(err.strip().splitlines()) == 1, err
    assert not out.exists()  # refused before validation builds any env or creates --out


def test_jobs_and_address_together_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("ray")
    rc = cli_main(["compare", "--methods", "dsrl", "--tasks", TASK, "--episodes", "2", "--out", "g",
                   "--backend", "ray", "--address", "auto", "--jobs", "4"])
    err = capsys.readouterr().err
    assert rc == 2 and "--jobs" in err and "--address" in err
    assert not Path("g").exists()


def test_which_exits_count_as_killed() -> None:
    for rc in (-signal.SIGKILL, -signal.SIGTERM, 128 + signal.SIGTERM, 137, 130):
        assert cmp.was_killed(rc), rc
    for rc in (0, 1, 2, None, -signal.SIGSEGV, 128 + signal.SIGSEGV):
        assert not cmp.was_killed(rc), rc


def test_an_orphan_is_restarted_only_after_an_attempt_of_the_same_grid(tmp_path: Path) -> None:
    """Data without a checkpoint left by this grid's killed attempt start again; anyone else's stay."""
    grid = cmp.Grid(["dsrl"], [TASK], [0], tmp_path, episodes=2)
    run = grid.runs()[0]
    run.seed_dir.mkdir(parents=True)
    (run.seed_dir / "config.json").write_text("{}")
    (run.seed_dir / "episodes.csv").write_text("episode\n0\n")
    (run.seed_dir / "traj").mkdir()
    run.log_path.write_text("$ an earlier command\n# pid 1 on a-node, attempt of grid other\n")
    for kwargs in ({}, {"attempt_of": "abc", "restart_own_orphan": True},  # no attempt of grid abc
                   {"attempt_of": "other", "restart_own_orphan": False}):
        with pytest.raises(cmp.OrphanRun, match="no checkpoint"):
            cmp.start_run(grid, run, **kwargs)
        assert sorted(p.name for p in run.seed_dir.iterdir()) == ["config.json", "episodes.csv", "traj"]
    with RunFolder(run.seed_dir):  # a process holds the folder: nothing is deleted
        with pytest.raises(RunDirError, match="in use"):
            cmp.start_run(grid, run, attempt_of="other", restart_own_orphan=True)
    assert (run.seed_dir / "episodes.csv").exists()
    started = cmp.start_run(grid, run, attempt_of="other", restart_own_orphan=True)
    assert started is not None and not started.resume
    try:
        assert not any((run.seed_dir / n).exists() for n in adapt_mod.SEED_DATA)
        assert cmp.attempts(run, "other") == 2  # the new attempt's `# pid` line
    finally:
        cmp.stop_run(started, timeout_s=30)
    assert cmp.was_killed(started.proc.returncode)  # stopped by SIGTERM during its imports


def test_a_task_waits_for_the_lock_of_a_killed_attempt(tmp_path: Path) -> None:
    cmp._wait_unlocked(tmp_path / "nothing", timeout_s=5)  # no lock file: at once
    folder = RunFolder(tmp_path / "seed_0").acquire()
    t0 = time.monotonic()
    cmp._wait_unlocked(folder.path, timeout_s=0.3, poll_s=0.05)  # held: waits out the timeout
    assert time.monotonic() - t0 >= 0.3
    folder.release()
    t0 = time.monotonic()
    cmp._wait_unlocked(folder.path, timeout_s=30, poll_s=0.05)
    assert time.monotonic() - t0 < 15.0  # returned on release, not at its 30 s timeout


def test_a_node_without_the_shared_folder_is_refused(tmp_path: Path) -> None:
    grid = cmp.Grid(["dsrl"], [TASK], [0], tmp_path, episodes=2)
    with pytest.raises(cmp.CompareError, match="does not see.*same path"):
        cmp.ray_run(grid, grid.runs()[0], "abc", fresh=True)
    assert not (tmp_path / "dsrl").exists()


def test_the_die_with_parent_wrapper_runs_the_command() -> None:
    prefix = cmp._die_with_parent()
    if not sys.platform.startswith("linux"):
        assert prefix == []
        return
    done = subprocess.run([*prefix, sys.executable, "-c", "import sys; sys.exit(7)"], timeout=30)
    assert done.returncode == 7  # exec'd into the command: its exit status is the command's
