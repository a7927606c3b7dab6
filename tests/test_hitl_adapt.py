"""`socnav-mj hitl adapt` on the in-process stand-in: tiny DSRL and Policy Decorator runs that are
interrupted (faults, SIGTERM) and resumed give the logs and parameters of an uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from run_checks import rows

from socnav_mj.cli import build_parser
from socnav_mj.cli import main as cli_main
from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy
from socnav_mj.hitl import cli as hitl_cli
from socnav_mj.hitl.safety import HitlFault
from socnav_mj.hitl.sim import InProcessLink
from socnav_mj.nets import GraphEncoder
from socnav_mj.pipeline import adapt as adapt_mod
from socnav_mj.pipeline.common import ConfigMismatchError, load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
EPISODES = 3
TINY = ["learning_starts=10", "batch_size=8", "hidden=[16,16]", "embed_dim=8"]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A tiny base and HITL settings with 3 s episodes (the stand-in's rules otherwise)."""
    d = tmp_path_factory.mktemp("hitl")
    torch.manual_seed(0)
    enc = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 8, "heads": 2, "num_layers": 1}
    DiffusionPolicy(GraphEncoder(**enc), 16, DiffusionConfig(hidden_dim=32),
                    encoder_config=enc).save(d / "base.pt")
    (d / "short.toml").write_text("[experiment]\ntime_limit = 3.0\n")
    return {"base": d / "base.pt", "settings": d / "short.toml"}


def argv(files: dict[str, Path], out: Path, method: str, *extra: str) -> list[str]:
    return ["hitl", "adapt", "--method", method, "--task", "Corridor5KeepLeft", "--episodes",
            str(EPISODES), "--seeds", "0", "--out", str(out), "--base", str(files["base"]),
            "--settings", str(files["settings"]), "--traj-window", "1", "--no-progress",
            *[x for s in TINY for x in ("--set", s)], *extra]


def run(files: dict[str, Path], out: Path, method: str, *extra: str) -> dict:
    return hitl_cli.run_adapt(build_parser().parse_args(argv(files, out, method, *extra)),
                              progress=False)


def assert_same_run(a: Path, b: Path) -> None:
    for name in ("episodes.csv", "base_episodes.csv"):
        assert rows(a / name) == rows(b / name), name
    sa = load_checkpoint(a / "checkpoint.pt", adapt_mod.CHECKPOINT_FORMAT)
    sb = load_checkpoint(b / "checkpoint.pt", adapt_mod.CHECKPOINT_FORMAT)
    flat_a, flat_b = [], []
    for state, flat in ((sa, flat_a), (sb, flat_b)):
        for value in state["agent"].values():
            if isinstance(value, dict):
                flat += [v for v in value.values() if isinstance(v, torch.Tensor)]
    assert len(flat_a) == len(flat_b) > 0
    assert all(torch.equal(x, y) for x, y in zip(flat_a, flat_b, strict=True))


@pytest.fixture(scope="module")
def reference(files, tmp_path_factory) -> dict[str, Path]:
    """Uninterrupted runs of both methods (3 episodes each, updates from step 10)."""
    out = {}
    for method in ("dsrl", "policy_decorator"):
        d = tmp_path_factory.mktemp(f"ref_{method}")
        result = run(files, d, method)
        assert result["runs"][0]["episodes"] == EPISODES and result["runs"][0]["updates"] > 0
        out[method] = d / "seed_0"
    return out


class PausingLink(InProcessLink):
    """The stand-in of `make_link`, whose odometry stops `after` link seconds after the link's
    first wait (after a resume's restore: from the restored time)."""

    def __init__(self, base, after: float, budget: list[int]) -> None:
        super().__init__(base)
        self.after, self.at, self.budget = after, None, budget

    def wait_until(self, t: float, timeout_wall: float = 5.0) -> bool:
        if self.at is None:
            self.at = self.now() + self.after
        ok = super().wait_until(t, timeout_wall)
        if self.now() >= self.at and self.budget[0] > 0 and not self.base.odometry_paused:
            self.budget[0] -= 1
            self.base.odometry_paused = True
        return ok


def pausing(monkeypatch: pytest.MonkeyPatch, after: float, times: int = 1) -> None:
    """`make_link` builds links whose odometry pauses; `times` pauses in all."""
    make, budget = hitl_cli.make_link, [times]
    monkeypatch.setattr(hitl_cli, "make_link",
                        lambda *a, **k: PausingLink(make(*a, **k).base, after, budget))


def test_dsrl_resumed_after_three_faults_equals_the_uninterrupted_run(
        files, reference, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    out = tmp_path / "run"
    seed_dir = out / "seed_0"
    with monkeypatch.context() as m:
        pausing(m, 1.0)  # during the very first episode: nothing is checkpointed yet
        with pytest.raises(HitlFault, match="stale_odometry"):
            run(files, out, "dsrl")
        assert not (seed_dir / "checkpoint.pt").exists()
        pausing(m, 6.0)  # the resume starts the seed afresh; this fault hits episode 1
        with pytest.raises(HitlFault, match="stale_odometry") as err:
            run(files, out, "dsrl", "--resume")
        assert err.value.event.episode == 1
        assert (seed_dir / "void_1" / "config.json").exists()  # the void start's files, kept
        assert load_checkpoint(seed_dir / "checkpoint.pt",
                               adapt_mod.CHECKPOINT_FORMAT)["episode"] == 1
        pausing(m, 3.0)  # once more, in pair 1: the command line resumes by itself this time
        assert cli_main(argv(files, out, "dsrl", "--resume", "--max-faults", "1", "--json")) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["faults_resumed"] == 1 and result["runs"][0]["episodes"] == EPISODES
    assert_same_run(reference["dsrl"], seed_dir)
    faults = [json.loads(x) for x in (seed_dir / "faults.jsonl").read_text().splitlines()]
    assert [(f["reason"], f["episode"]) for f in faults] == [("stale_odometry", 0),
                                                             ("stale_odometry", 1),
                                                             ("stale_odometry", 1)]
    timing = json.loads((seed_dir / "link_timing.json").read_text())
    assert timing["train"]["episodes"] == EPISODES and timing["base"]["episodes"] == EPISODES
    assert timing["train"]["odom_age_mean"]["max"] < 0.05


def test_policy_decorator_sigterm_then_resume_equals_the_uninterrupted_run(
        files, reference, tmp_path: Path) -> None:
    out = tmp_path / "run"
    log, ckpt = out / "seed_0" / "episodes.csv", out / "seed_0" / "checkpoint.pt"
    cmd = [sys.executable, "-m", "socnav_mj.cli", *argv(files, out, "policy_decorator")]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        # episode 0 checkpointed and episode 1's training row logged: the signal lands in pair 1
        if ckpt.exists() and log.exists() and len(log.read_text().splitlines()) >= 3:
            break
        time.sleep(0.02)
    assert proc.poll() is None, f"the run ended before the signal: {proc.communicate()[1][-2000:]}"
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, stderr[-2000:]
    assert "--resume" in stderr and len(rows(log)) < EPISODES + (1 if "void" in stderr else 0)
    assert load_checkpoint(ckpt, adapt_mod.CHECKPOINT_FORMAT)["episode"] >= 1
    run(files, out, "policy_decorator", "--resume")
    assert_same_run(reference["policy_decorator"], out / "seed_0")


def test_a_resume_with_other_hitl_settings_is_refused(files, reference, tmp_path: Path) -> None:
    other = tmp_path / "other.toml"
    other.write_text("[experiment]\ntime_limit = 3.0\n[area]\nscale = 0.7\n")
    out = reference["dsrl"].parent
    args = argv(files, out, "dsrl", "--resume")
    args[args.index("--settings") + 1] = str(other)
    with pytest.raises(ConfigMismatchError, match="HITL settings differ"):
        hitl_cli.run_adapt(build_parser().parse_args(args), progress=False)


def test_the_shipped_base_policy_drives_the_hitl_env() -> None:
    from socnav_mj.eval.rollout import run_episode
    from socnav_mj.hitl.env import HitlEnv
    from socnav_mj.policies import load_base_policy

    env = HitlEnv("Corridor5KeepRight")
    policy = load_base_policy(None)
    ep = run_episode(env, policy, 2000)
    assert ep.steps >= 1 and np.isfinite(ep.ret)
    assert ep.success or ep.collision or ep.timeout or env._left_area
    env.close()


def test_a_fresh_start_into_a_run_is_refused_before_anything_is_written(files, reference) -> None:
    from socnav_mj.pipeline.common import RunDirError

    record = reference["dsrl"] / "hitl.json"
    before = record.read_text()
    with pytest.raises(RunDirError, match="already holds a run"):
        run(files, reference["dsrl"].parent, "dsrl", "--set", "learning_starts=11")
    assert record.read_text() == before


def test_device_is_checked_by_the_parser_and_kept_in_the_resume_command(files, tmp_path: Path,
                                                                         capsys) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(argv(files, tmp_path / "x", "dsrl", "--device", "gpu"))
    assert "--device" in capsys.readouterr().err
    args = build_parser().parse_args(argv(files, tmp_path / "x", "dsrl", "--device", "cpu"))
    assert args.device == "cpu"
    cmd = hitl_cli._command_line(args)
    assert cmd[cmd.index("--device") + 1] == "cpu"
    plain = build_parser().parse_args(argv(files, tmp_path / "x", "dsrl"))
    assert plain.device is None and "--device" not in hitl_cli._command_line(plain)


def test_a_live_view_changes_nothing_of_the_run(files, reference, tmp_path: Path, capsys) -> None:
    """`--live 0` (any free port): the view is announced, the run is the uninterrupted reference's
    episode for episode, and the flag is kept in the resume command; a bad address is a parse
    error that names it."""
    pytest.importorskip("foxglove")
    run(files, tmp_path, "dsrl", "--live", "0")
    assert "live view on ws://127.0.0.1:" in capsys.readouterr().err
    assert_same_run(tmp_path / "seed_0", reference["dsrl"])
    args = build_parser().parse_args(argv(files, tmp_path, "dsrl", "--live", "127.0.0.1:0"))
    cmd = hitl_cli._command_line(args)
    assert cmd[cmd.index("--live") + 1] == "127.0.0.1:0"
    with pytest.raises(SystemExit):
        build_parser().parse_args(argv(files, tmp_path, "dsrl", "--live", "localhost:port"))
    assert "expected [HOST:]PORT" in capsys.readouterr().err


def test_the_traj_figure_draws_a_recorded_hitl_episode(reference, tmp_path: Path) -> None:
    """experiments/hitl_traj_compare.py on a real (tiny) HITL run folder: it picks a recorded
    episode, copies its base and DSRL trajectories next to the figure and draws them."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "hitl_traj_compare", ROOT / "experiments" / "hitl_traj_compare.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    root = tmp_path / "runs"
    (root / "dsrl" / "Corridor5KeepLeft").mkdir(parents=True)
    (root / "dsrl" / "Corridor5KeepLeft" / "seed_0").symlink_to(reference["dsrl"])
    assert (reference["dsrl"] / "hitl.json").is_file()  # the run's record of its [area]
    assert mod._area(root / "dsrl" / "Corridor5KeepLeft" / "seed_0")["width"] == 6.0
    out = tmp_path / "out"
    assert mod.main([str(root), str(out)]) == 0
    copied = sorted(p.name for p in (out / "traj_compare" / "Corridor5KeepLeft" / "traj").iterdir())
    last = EPISODES - 1  # --traj-window 1: only the last episode is recorded
    assert copied == [f"adapted_{last:05d}.npz", f"base_{last:05d}.npz"]
    assert (out / "real_traj_compare.png").stat().st_size > 10_000
    # the run folder gone: the pair copied before is the record, and the figure is drawn from it
    (out / "real_traj_compare.png").unlink()
    assert mod.main([str(tmp_path / "nothing"), str(out)]) == 0
    assert (out / "real_traj_compare.png").stat().st_size > 10_000
    # no run and no record: a message, status 1
    assert mod.main([str(tmp_path / "nothing"), str(tmp_path / "empty")]) == 1
