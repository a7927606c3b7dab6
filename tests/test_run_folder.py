"""Run folders keep data safe: one writer per folder, no resume without a checkpoint, nothing written
before the arguments are validated, orphaned temporary files cleaned, SIGTERM/SIGINT end a run with a
checkpoint and a resume hint, and `adapt --no-base-reference` finishes with a summary.

Tiny runs (a toy base, a few episodes or steps) keep the file to about a minute.
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from run_checks import rows

from socnav_mj.cli import main
from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy
from socnav_mj.nets import GraphEncoder
from socnav_mj.pipeline import adapt as adapt_mod
from socnav_mj.pipeline.adapt import AdaptSettings, adapt_seed
from socnav_mj.pipeline.common import (
    ConfigMismatchError,
    PipelineError,
    RunDirError,
    load_checkpoint,
)

ROOT = Path(__file__).resolve().parents[1]
TINY = {"learning_starts": 30, "batch_size": 16, "hidden": [16, 16], "embed_dim": 8}
TINY_SAC = ["learning_starts=50", "batch_size=16", "embed_dim=8", "hidden=[16,16]"]
ENV = dict(os.environ, OMP_NUM_THREADS="1")


def tiny_base(path: Path | None = None) -> DiffusionPolicy:
    torch.manual_seed(0)
    enc = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 8, "heads": 2, "num_layers": 1}
    base = DiffusionPolicy(GraphEncoder(**enc), 16, DiffusionConfig(hidden_dim=32), encoder_config=enc)
    if path is not None:
        base.save(path)
    return base


def settings(episodes: int = 4, **kw: object) -> AdaptSettings:
    return AdaptSettings(task="Corridor5KeepRight", robot="holonomic", episodes=episodes,
                         overrides=dict(TINY), traj_window=2, **kw)  # fmt: skip


def adapt_args(base: Path, out: Path, episodes: int = 4, *extra: str) -> list[str]:
    args = ["adapt", "--task", "Corridor5KeepRight", "--robot", "holonomic", "--base", str(base),
            "--episodes", str(episodes), "--seeds", "0", "--out", str(out), "--window", "2",
            "--no-progress", *extra]  # fmt: skip
    return args + [a for k, v in TINY.items() for a in ("--set", f"{k}={v}".replace(" ", ""))]


def pretrain_args(out: Path, robot: str = "holonomic", *extra: str) -> list[str]:
    return ["pretrain", "--algo", "sac", "--robot", robot, "--steps", "60", "--out", str(out),
            "--eval-episodes", "0", "--no-progress", *[x for o in TINY_SAC for x in ("--override", o)],
            *extra]  # fmt: skip


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under `folder` (except the lock) by relative path, with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != "lock"}  # fmt: skip


def tensors(tree: object, prefix: str = "") -> dict[str, torch.Tensor]:
    """Every tensor of a nested state dict, by path."""
    if isinstance(tree, torch.Tensor):
        return {prefix: tree}
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in tensors(sub, f"{prefix}/{key}").items()}
    if isinstance(tree, list | tuple):
        return {k: v for i, sub in enumerate(tree) for k, v in tensors(sub, f"{prefix}/{i}").items()}
    return {}


@pytest.fixture(scope="module")
def base_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("base") / "base.pt"
    tiny_base(path)
    return path


# ------------------------------------------------------------------------- 1. one writer per folder
def test_a_second_writer_is_refused_naming_the_lock_and_its_holder(tmp_path: Path, base_file: Path,
                                                                   capsys) -> None:  # fmt: skip
    out = tmp_path / "run"
    (out / "seed_0").mkdir(parents=True)
    # another process holding the locks would hold them exactly like this
    with open(out / "seed_0" / "lock", "w") as seed_lock, open(out / "lock", "w") as held:
        for f in (seed_lock, held):
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            f.write(f"{os.getpid()}\n")
            f.flush()
        assert main(adapt_args(base_file, out, 2)) == 2  # an adapt run of the same seed
        err = capsys.readouterr().err
        assert str(out / "seed_0" / "lock") in err and f"pid {os.getpid()}" in err, err
        assert main(pretrain_args(out)) == 2
        err = capsys.readouterr().err
        assert str(out / "lock") in err and f"pid {os.getpid()}" in err, err
    # neither wrote anything
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == ["lock", "seed_0", "seed_0/lock"]


def collect_args(out: Path, *extra: str) -> list[str]:
    return ["collect", "--expert", "ref:orca", "--task", "Circle15", "--num-pedestrians", "5",
            "--episodes", "6", "--envs", "2", "--shard-size", "3", "--out", str(out), "--no-progress",
            *extra]  # fmt: skip


def distill_args(data: Path, out: Path, *extra: str) -> list[str]:
    return ["distill", "--data", str(data), "--out", str(out), "--steps", "6", "--batch", "8",
            "--checkpoint-every-steps", "3", "--set", "embed_dim=8", "--hidden-dim", "16",
            "--no-progress", *extra]  # fmt: skip


def hold_lock(folder: Path):
    """Hold `folder`'s lock as another process running a command there would."""
    held = open(folder / "lock", "w")  # noqa: SIM115 - closed by the caller
    fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
    held.write(f"{os.getpid()}\n")
    held.flush()
    return held


def test_collect_then_distill_run_folders_and_a_second_writer_is_refused(tmp_path: Path,
                                                                         capsys) -> None:
    data, run = tmp_path / "data", tmp_path / "distill"
    assert main(collect_args(data)) == 0
    assert sorted(p.name for p in data.iterdir()) == ["dataset.npz", "lock", "manifest.json"]
    assert main(distill_args(data, run)) == 0  # --data takes the collect's run folder
    assert {"base.pt", "config.json", "loss.csv", "val.csv", "state.pt", "lock"} == \
        {p.name for p in run.iterdir()}
    from socnav_mj.pipeline.collect import load_dataset
    from socnav_mj.policies import load_base_policy

    meta = load_base_policy(run / "base.pt").metadata
    assert [d["path"] for d in meta["datasets"]] == [str(data / "dataset.npz")]
    assert meta["datasets"][0]["steps"] == load_dataset(data).steps > 0
    capsys.readouterr()
    before = {folder: snapshot(folder) for folder in (data, run)}
    for folder, args in ((data, collect_args(data, "--force")),
                         (run, distill_args(data, run, "--resume"))):
        with hold_lock(folder):
            assert main(args) == 2
        err = capsys.readouterr().err
        assert str(folder / "lock") in err and f"pid {os.getpid()}" in err, err
    # a fresh start into either folder is refused too, and neither was touched
    assert main(collect_args(data)) == 2 and "already holds" in capsys.readouterr().err
    assert main(distill_args(data, run)) == 2 and "already holds" in capsys.readouterr().err
    assert main(distill_args(data, data)) == 2  # the dataset's folder is not distill's
    assert "is a collect run folder" in capsys.readouterr().err
    assert {folder: snapshot(folder) for folder in (data, run)} == before


def test_a_second_collect_into_the_same_folder_is_refused_before_any_write(tmp_path: Path,
                                                                           capsys) -> None:
    data = tmp_path / "d"
    data.mkdir()
    with hold_lock(data):
        assert main(collect_args(data)) == 2
    err = capsys.readouterr().err
    assert str(data / "lock") in err and f"pid {os.getpid()}" in err, err
    assert sorted(p.name for p in data.iterdir()) == ["lock"]


def test_run_folder_lock_in_process(tmp_path: Path) -> None:
    from socnav_mj.pipeline.run_folder import RunFolder, RunFolderLocked

    with RunFolder(tmp_path / "r"):
        with pytest.raises(RunFolderLocked, match=rf"pid {os.getpid()}.*lock"):
            RunFolder(tmp_path / "r").acquire()
        # the seed folder of an adapt run is locked for the whole seed too
        with pytest.raises(RunFolderLocked, match="lock"):
            adapt_seed(settings(), 0, tmp_path / "r", progress=False, base=tiny_base())
    with RunFolder(tmp_path / "r"):  # released: the next writer gets it
        pass


# --------------------------------------------------------------- 2. no resume without a checkpoint
def test_resume_without_a_checkpoint_is_refused_and_leaves_the_logs(tmp_path: Path) -> None:
    d = tmp_path / "seed_0"
    s = settings(checkpoint_minutes=60.0)  # killed after episode 1, before its first checkpoint
    with pytest.raises(adapt_mod._SimulatedCrash):
        adapt_seed(s, 0, d, progress=False, base=tiny_base(), crash_after=1)
    assert not (d / "checkpoint.pt").exists() and len(rows(d / "episodes.csv")) == 1
    before = snapshot(d)
    with pytest.raises(RunDirError, match="no checkpoint"):
        adapt_seed(s, 0, d, resume=True, progress=False, base=tiny_base())
    with pytest.raises(RunDirError, match="already holds"):  # nor is a fresh start allowed over it
        adapt_seed(s, 0, d, progress=False, base=tiny_base())
    assert snapshot(d) == before


def test_pretrain_and_distill_resume_without_a_checkpoint_are_refused(tmp_path: Path) -> None:
    run = tmp_path / "pt"
    assert main(pretrain_args(run)) == 0
    (run / "checkpoint.pt").unlink()  # a run killed before its first checkpoint looks like this
    before = snapshot(run)
    assert (run / "tb").is_dir() and any(k.startswith("tb/") for k in before)
    assert main([*pretrain_args(run), "--resume"]) == 2
    assert snapshot(run) == before  # logs and TensorBoard events untouched
    assert main(pretrain_args(tmp_path / "fresh", "holonomic", "--resume")) == 2  # nothing to resume

    from socnav_mj.pipeline.collect import CollectSpec, _env_factory, collect, resolve_expert
    from socnav_mj.pipeline.distill import DistillSpec, distill

    spec = CollectSpec(task="Circle15", robot="holonomic", num_pedestrians=5, episodes=6, num_envs=2,
                       shard_size=3)  # fmt: skip
    env = _env_factory(spec)()
    data = tmp_path / "d"
    collect([resolve_expert("ref:orca", env)], data, spec, progress=False)
    env.close()
    dspec = DistillSpec(steps=6, batch=8, checkpoint_every=3, log_every=1, embed_dim=8, hidden_dim=16)
    distill([data], tmp_path / "dr", dspec, progress=False, stop_after=3)
    with pytest.raises(ConfigMismatchError, match=r"config.json differs .*spec\.lr: run has 0\.0003"):
        distill([data], tmp_path / "dr", dataclasses.replace(dspec, lr=1e-2), progress=False,
                resume=True)  # fmt: skip
    (tmp_path / "dr" / "state.pt").unlink()
    before = snapshot(tmp_path / "dr")
    with pytest.raises(PipelineError, match="no checkpoint"):
        distill([data], tmp_path / "dr", dspec, progress=False, resume=True)
    assert snapshot(tmp_path / "dr") == before
    # collect: the manifest is its checkpoint; a --resume without one is refused the same way
    (data / "manifest.json").unlink()
    before = snapshot(data)
    assert main([*collect_args(data), "--resume"]) == 2
    assert snapshot(data) == before
    assert main([*collect_args(tmp_path / "fresh_data"), "--resume"]) == 2  # nothing to resume


# ---------------------------------------------------------- 3. SIGTERM / SIGINT: checkpoint + hint
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_checkpoints_prints_the_resume_command_and_resumes_exactly(
    sig: signal.Signals, tmp_path: Path, base_file: Path
) -> None:
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "socnav_mj.cli", *adapt_args(base_file, out, 5)]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    log = out / "seed_0" / "episodes.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists() and len(log.read_text().splitlines()) >= 2:  # the first episode row
            break
        time.sleep(0.02)
    assert proc.poll() is None, f"run ended before the signal: {proc.communicate()[1][-2000:]}"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + int(sig), err[-2000:]
    state = load_checkpoint(out / "seed_0" / "checkpoint.pt", adapt_mod.CHECKPOINT_FORMAT)
    stopped_at = int(state["episode"])
    assert 1 <= stopped_at < 5 and len(rows(log)) == stopped_at  # the episode in progress finished
    hint = [line for line in err.splitlines() if "--resume" in line]
    assert len(hint) == 1, err[-2000:]
    resume = shlex.split(hint[0].split(": ", 2)[-1])
    assert resume[:2] == ["socnav-mj", "adapt"] and resume[-1] == "--resume"
    done = subprocess.run([sys.executable, "-m", "socnav_mj.cli", *resume[1:]], cwd=ROOT, env=ENV,
                          capture_output=True, text=True, timeout=180)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert [r["episode"] for r in rows(log)] == [str(i) for i in range(5)]  # no row twice
    ref = tmp_path / "ref" / "seed_0"
    adapt_seed(settings(5), 0, ref, progress=False, base=tiny_base())
    a = load_checkpoint(ref / "checkpoint.pt", adapt_mod.CHECKPOINT_FORMAT)
    b = load_checkpoint(out / "seed_0" / "checkpoint.pt", adapt_mod.CHECKPOINT_FORMAT)
    ta, tb = tensors(a["agent"]), tensors(b["agent"])
    assert ta.keys() == tb.keys() and len(ta) > 10
    for name, tensor in ta.items():
        assert torch.equal(tensor, tb[name]), name  # the same final parameters and optimiser state
    assert rows(ref / "episodes.csv") == rows(log)


def test_pretrain_sigterm_checkpoints_and_its_resume_hint_finishes_the_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = pretrain_args(out)
    args[args.index("--steps") + 1] = "1500"
    cmd = [sys.executable, "-m", "socnav_mj.cli", *args, "--json"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    progress = out / "progress.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if progress.exists() and len(progress.read_text().splitlines()) >= 2:  # the first episode row
            break
        time.sleep(0.02)
    assert proc.poll() is None, f"run ended before the signal: {proc.communicate()[1][-2000:]}"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    state = load_checkpoint(out / "checkpoint.pt", "socnav_mj.pretrain.checkpoint/1")
    assert 0 < int(state["loop"]["env_steps"]) < 1500 and not state["complete"]
    hint = [line for line in err.splitlines() if "--resume" in line]
    assert len(hint) == 1, err[-2000:]
    resume = shlex.split(hint[0].split(": ", 2)[-1])
    assert resume[:2] == ["socnav-mj", "pretrain"] and resume[-1] == "--resume"
    done = subprocess.run([sys.executable, "-m", "socnav_mj.cli", *resume[1:]], cwd=ROOT, env=ENV,
                          capture_output=True, text=True, timeout=180)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert load_checkpoint(out / "checkpoint.pt", "socnav_mj.pretrain.checkpoint/1")["complete"]


# -------------------------------------------------------------- 4. validate before the first write
def test_pretrain_with_a_bad_robot_writes_nothing_and_the_corrected_rerun_works(tmp_path: Path,
                                                                                capsys) -> None:  # fmt: skip
    out = tmp_path / "run"
    assert main(pretrain_args(out, "tank")) == 2
    assert "tank" in capsys.readouterr().err
    assert not out.exists()
    assert main(pretrain_args(out)) == 0
    assert (out / "checkpoint.pt").is_file() and (out / "expert.pt").is_file()


def test_adapt_with_a_bad_robot_writes_nothing(tmp_path: Path, base_file: Path) -> None:
    out = tmp_path / "run"
    args = adapt_args(base_file, out, 2)
    args[args.index("holonomic")] = "tank"
    assert main(args) == 2 and not out.exists()


# ------------------------------------------------------------------ 5. orphaned temporaries cleaned
def test_orphaned_temporary_files_are_removed_when_the_folder_is_opened(tmp_path: Path) -> None:
    d = tmp_path / "seed_0"
    adapt_seed(settings(2), 0, d, progress=False, base=tiny_base())
    orphans = [d / ".checkpoint.pt.k1ll3d.tmp", d / "traj" / ".adapted_00001.npz.x9y8z7.tmp"]
    for p in orphans:
        p.write_bytes(b"half a checkpoint")
    keep = d / "notes.tmp"  # not one of ours (no leading dot): left alone
    keep.write_text("mine")
    adapt_seed(settings(3), 0, d, resume=True, progress=False, base=tiny_base())
    assert not any(p.exists() for p in orphans) and keep.read_text() == "mine"
    assert [r["episode"] for r in rows(d / "episodes.csv")] == ["0", "1", "2"]


# ------------------------------------------------------------------ 6. no base reference
def test_adapt_without_base_reference_ends_with_a_summary(tmp_path: Path, base_file: Path,
                                                          capsys) -> None:  # fmt: skip
    out = tmp_path / "run"
    assert main(adapt_args(base_file, out, 2, "--no-base-reference")) == 0
    text = capsys.readouterr().out
    assert "final window (episodes 1..2)" in text and "success_rate" in text, text
    assert "diff" not in text and "check " not in text  # no base: no differences, no targets
    assert not (out / "seed_0" / "base_episodes.csv").exists() or not rows(
        out / "seed_0" / "base_episodes.csv")
    assert (out / "adapt_summary.json").is_file()


def test_stopped_exit_reports_the_signal_the_place_and_the_resume_command(capsys) -> None:
    from socnav_mj.pipeline.run_folder import stopped_exit

    assert stopped_exit("adapt", {"stopped_by_signal": None}, "", ["socnav-mj", "adapt"], True) is None
    assert capsys.readouterr().out == ""
    result = {"stopped_by_signal": 15, "episodes": 3}
    code = stopped_exit("distill", result, " at step 7", ["socnav-mj", "distill", "--out", "r x"], True)
    out, err = capsys.readouterr()
    assert code == 128 + 15
    assert err.strip() == ("socnav-mj distill: stopped by signal 15 at step 7. to continue this run: "
                           "socnav-mj distill --out 'r x' --resume")
    assert json.loads(out) == result
