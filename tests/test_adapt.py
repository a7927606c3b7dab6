"""`socnav-mj adapt`: exact resume after a crash and after a real SIGKILL, run-directory safety, CLI."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from run_checks import agent_tensors, rows

from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy
from socnav_mj.eval.suites import TEST_SEEDS, VAL_SEEDS
from socnav_mj.nets import GraphEncoder
from socnav_mj.pipeline import adapt as adapt_mod
from socnav_mj.pipeline.adapt import AdaptSettings, adapt_seed, register, train_seed
from socnav_mj.pipeline.common import ConfigMismatchError, RunDirError

ROOT = Path(__file__).resolve().parents[1]
TINY = {"learning_starts": 30, "batch_size": 16, "hidden": [16, 16], "embed_dim": 8}
# columns that depend on wall-clock time are excluded from the bit-identity comparison


def tiny_base(path: Path | None = None) -> DiffusionPolicy:
    torch.manual_seed(0)
    enc = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 8, "heads": 2, "num_layers": 1}
    base = DiffusionPolicy(GraphEncoder(**enc), 16, DiffusionConfig(hidden_dim=32), encoder_config=enc)
    if path is not None:
        base.save(path)
    return base


def settings(episodes: int = 6, **kw: object) -> AdaptSettings:
    return AdaptSettings(task="Corridor5KeepRight", robot="holonomic", episodes=episodes,
                         overrides=dict(TINY), checkpoint_every=2, traj_window=2, **kw)


def assert_same_run(a: Path, b: Path) -> None:
    ta, tb = agent_tensors(a), agent_tensors(b)
    assert ta.keys() == tb.keys()
    for k in ta:
        assert torch.equal(ta[k], tb[k]), f"{k} differs after resume"
    for name in ("episodes.csv", "base_episodes.csv"):
        assert rows(a / name) == rows(b / name), name


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One uninterrupted tiny run (holonomic, 6 episodes, updates from step 30)."""
    d = tmp_path_factory.mktemp("ref") / "seed_0"
    out = adapt_seed(settings(), 0, d, progress=False, base=tiny_base())
    assert out["updates"] > 50 and out["episodes"] == 6
    return d


def test_crash_and_resume_is_bit_identical(reference: Path, tmp_path: Path) -> None:
    d = tmp_path / "seed_0"
    with pytest.raises(adapt_mod._SimulatedCrash):  # dies after episode 5; last checkpoint at 4
        adapt_seed(settings(), 0, d, progress=False, base=tiny_base(), crash_after=5)
    assert len(rows(d / "episodes.csv")) == 5  # the row written after the checkpoint is there ...
    adapt_seed(settings(), 0, d, resume=True, progress=False, base=tiny_base())
    assert_same_run(reference, d)  # ... and was truncated and rewritten identically
    assert [r["episode"] for r in rows(d / "episodes.csv")] == [str(i) for i in range(6)]
    assert sorted(p.name for p in (d / "traj").iterdir()) == [
        "adapted_00004.npz", "adapted_00005.npz", "base_00004.npz", "base_00005.npz"]


def test_sigkill_and_resume_is_bit_identical(reference: Path, tmp_path: Path) -> None:
    base_path = tmp_path / "base.pt"
    tiny_base(base_path)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "socnav_mj.pipeline.adapt", "--task", "Corridor5KeepRight", "--robot",
           "holonomic", "--base", str(base_path), "--episodes", "6", "--seeds", "0", "--out", str(out),
           "--checkpoint-every-episodes", "2", "--no-progress", "--json"]
    cmd += [a for k, v in TINY.items() for a in ("--set", f"{k}={v}".replace(" ", ""))]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    # traj_window is not a CLI flag (default 100 >= 6 episodes); the reference recorded 2, which only
    # changes which .npz files exist, not the parameters or logs compared below
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ckpt, log = out / "seed_0" / "checkpoint.pt", out / "seed_0" / "episodes.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if ckpt.exists() and log.exists() and len(log.read_text().splitlines()) >= 4:  # >= 3 episodes
            break
        time.sleep(0.05)
    assert proc.poll() is None, f"run ended before it could be killed: {proc.stderr.read().decode()[-2000:]}"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = len(rows(log))
    assert 3 <= killed_at < 6
    done = subprocess.run([*cmd, "--resume"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-2000:]
    assert_same_run(reference, out / "seed_0")


def test_extending_a_finished_run_continues_it_and_records_the_new_target(reference: Path, tmp_path: Path) -> None:
    d = tmp_path / "seed_0"
    adapt_seed(settings(episodes=4), 0, d, progress=False, base=tiny_base())
    assert json.loads((d / "config.json").read_text())["settings"]["episodes"] == 4
    adapt_seed(settings(episodes=6), 0, d, resume=True, progress=False, base=tiny_base())
    config = json.loads((d / "config.json").read_text())
    assert config["settings"]["episodes"] == 6 and config["episodes_history"] == [4, 6]
    assert [r["episode"] for r in rows(d / "episodes.csv")] == [str(i) for i in range(6)]
    assert rows(d / "episodes.csv") == rows(reference / "episodes.csv")  # 4 + 2 episodes == 6 in one go
    adapt_seed(settings(episodes=5), 0, d, resume=True, progress=False, base=tiny_base())  # nothing to do
    assert json.loads((d / "config.json").read_text())["settings"]["episodes"] == 6


def test_run_directory_safety(reference: Path, tmp_path: Path) -> None:
    with pytest.raises(RunDirError, match="--resume"):
        adapt_seed(settings(), 0, reference, progress=False, base=tiny_base())
    with pytest.raises(ConfigMismatchError, match="batch_size"):
        s = settings()
        s.overrides["batch_size"] = 8
        adapt_seed(s, 0, reference, resume=True, progress=False, base=tiny_base())
    with pytest.raises(ConfigMismatchError, match="seed"):
        adapt_seed(settings(), 1, reference, resume=True, progress=False, base=tiny_base())


def test_episode_schedule_runs_steps_times_utd_updates(tmp_path: Path) -> None:
    s = settings(episodes=3, update_schedule="episode")
    s.overrides["learning_starts"] = 1
    out = adapt_seed(s, 0, tmp_path / "seed_0", progress=False, base=tiny_base())
    r = rows(tmp_path / "seed_0" / "episodes.csv")
    steps = [int(x["steps"]) for x in r]
    # no update before the buffer holds a batch (16); afterwards every episode adds steps x utd updates
    expected, total, n = [], 0, 0
    for k in steps:
        total += k
        n += k if total >= 16 else 0
        expected.append(n)
    assert [int(x["updates"]) for x in r] == expected and out["updates"] == expected[-1]


def test_training_seeds_are_disjoint_from_evaluation_suites() -> None:
    seen = {train_seed(s, e) for s in range(5) for e in (0, 1, 4999, 99_999)}
    assert not seen & set(TEST_SEEDS) and not seen & set(VAL_SEEDS) and len(seen) == 20
    with pytest.raises(ValueError):
        train_seed(0, 100_000)


def test_register_adds_the_adapt_subcommand() -> None:
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["adapt", "--task", "Circle15", "--episodes", "10", "--seeds", "0", "1",
                              "--out", "x", "--update-schedule", "episode", "--set", "utd=0.5", "--json"])
    assert args.func is adapt_mod.cmd_adapt and args.seeds == [0, 1] and args.method == "dsrl"
    assert adapt_mod._parse_override("hidden=[8, 8]") == ("hidden", [8, 8])
    assert adapt_mod._parse_override("update_order=sac_core") == ("update_order", "sac_core")


def test_warmup_episodes_are_the_base_episodes(tmp_path: Path) -> None:
    """Warm-up plays the base with the reference's noise stream: identical rows (common random numbers)."""
    s = settings(episodes=3)
    s.overrides["learning_starts"] = 10_000
    adapt_seed(s, 0, tmp_path / "seed_0", progress=False, base=tiny_base())
    cols = adapt_mod.EPISODE_COLUMNS
    ad, bs = rows(tmp_path / "seed_0" / "episodes.csv"), rows(tmp_path / "seed_0" / "base_episodes.csv")
    assert [{k: r[k] for k in cols} for r in ad] == bs and all(r["phase"] == "warmup" for r in ad)


def test_demo_without_base_names_the_file_and_the_build_command(tmp_path: Path, capsys) -> None:
    from socnav_mj import demo

    missing = tmp_path / "base_qsm_multiseed.pt"
    assert demo.main(["--base", str(missing), "--out", str(tmp_path / "demo")]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "socnav-mj build-base" in err and not (tmp_path / "demo").exists()


def test_plots_from_a_real_run(reference: Path, tmp_path: Path) -> None:
    from socnav_mj.eval.plots import (
        plot_learning_curves,
        plot_trajectories,
        select_episodes,
        write_summary,
    )
    from socnav_mj.eval.protocol import analyse_run

    r = analyse_run(reference.parent, window=2, task="Corridor5KeepRight")
    assert r["episodes"] == [2, 4, 6] and r["checks"]["success_preserved"] in (True, False)
    eps = select_episodes(reference, 3, window=2)
    assert eps == [4, 5]  # only the last traj_window=2 episodes were recorded
    for path in (plot_learning_curves({"KR": r}, tmp_path / "c.png"),
                 plot_trajectories([("KR", reference, eps)], tmp_path / "t.png"),
                 *write_summary({"KR": r}, tmp_path)):
        assert path.stat().st_size > 0
