"""`socnav-mj pretrain`: end-to-end runs, exact kill-and-resume, and the errors of a bad resume.

Tiny networks and short runs keep the file under a minute; the checks are bit-exact, so any state
that a checkpoint forgets (an RNG, an optimiser moment, the episode in progress) makes them fail.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from socnav_mj.cli import main
from socnav_mj.pipeline.common import CheckpointError, ConfigMismatchError, RunDirError
from socnav_mj.pipeline.pretrain import (
    CKPT_FORMAT,
    RunSpec,
    load_expert,
    make_env,
    parse_overrides,
    train,
    train_episode_seed,
)

TINY = {
    "sac": {"learning_starts": 100, "batch_size": 32, "embed_dim": 8, "hidden": [32, 32]},
    "qsm": {"learning_starts": 100, "batch_size": 32, "embed_dim": 8, "actor_hidden": [32, 32],
            "critic_hidden": [32, 32], "time_hidden": 16, "time_fourier_dim": 16},
}  # fmt: skip


def spec(algo: str, steps: int, **kw: object) -> RunSpec:
    args = {"seed": 3, "eval_every": 0, "eval_episodes": 2, "overrides": TINY[algo]} | kw
    return RunSpec(algo=algo, steps=steps, **args)  # type: ignore[arg-type]


def ckpt(run: Path) -> dict:
    return torch.load(run / "checkpoint.pt", weights_only=True)


def flat(tree: object, prefix: str = "") -> dict[str, object]:
    """Nested dicts/lists -> {path: leaf} for exact comparisons."""
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in flat(sub, f"{prefix}{key}/").items()}
    if isinstance(tree, list | tuple):
        return {k: v for i, sub in enumerate(tree) for k, v in flat(sub, f"{prefix}{i}/").items()}
    return {prefix: tree}


def assert_same_state(a: dict, b: dict) -> None:
    fa, fb = flat({k: a[k] for k in ("agent", "replay", "rng")}), flat(
        {k: b[k] for k in ("agent", "replay", "rng")}
    )
    assert fa.keys() == fb.keys()
    for k, va in fa.items():
        vb = fb[k]
        if isinstance(va, torch.Tensor):
            assert va.dtype == vb.dtype and torch.equal(va, vb), k
        else:
            assert va == vb, k
    for k in ("env_steps", "episodes", "updates", "ep_len", "ep_return"):
        assert a["loop"][k] == b["loop"][k], k
    assert torch.equal(a["loop"]["ep_actions"], b["loop"]["ep_actions"])


def rows(path: Path, drop: tuple[str, ...] = ("wall_s", "sps", "ups")) -> list[dict[str, str]]:
    with open(path) as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


@pytest.mark.parametrize("algo", ["sac", "qsm"])
def test_tiny_run_end_to_end(algo: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / algo
    args = ["pretrain", "--algo", algo, "--task", "Square30-v0", "--seed", "0", "--steps", "300",
            "--out", str(out), "--eval-every", "150", "--eval-episodes", "2", "--json",
            "--no-progress"] + [a for k, v in TINY[algo].items()
                                for a in ("--override", f"{k}={json.dumps(v)}")]  # fmt: skip
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["complete"] and res["env_steps"] == 300 and res["updates"] == 200
    for name in ("config.json", "progress.csv", "eval.csv", "checkpoint.pt", "expert.pt"):
        assert (out / name).is_file(), name
    assert any((out / "tb").iterdir())
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["algo"] == algo and cfg["task"] == "Square30-v0" and cfg["seed"] == 0
    assert cfg["hparams"]["batch_size"] == 32 and cfg["versions"]["torch"].startswith("2.")
    assert cfg["command"][:2] == ["socnav-mj", "pretrain"]
    prog = rows(out / "progress.csv")
    assert int(prog[-1]["env_steps"]) <= 300 and int(prog[-1]["episodes"]) == res["episodes"]
    assert sum(int(r["ep_len"]) for r in prog) == int(prog[-1]["env_steps"])
    assert prog[-1]["critic_loss"] != "" and prog[0]["critic_loss"] == ""  # updates after 100
    ev = rows(out / "eval.csv")
    assert [int(r["env_steps"]) for r in ev] == [150, 300]
    state = ckpt(out)
    assert state["format"] == CKPT_FORMAT and state["complete"]
    assert int(state["replay"]["size"]) == 300
    expert = load_expert(out / "expert.pt")
    assert (out / "expert.pt").stat().st_size < 1_000_000
    env = make_env("Square30", "holonomic")
    obs, _ = env.reset(seed=1000)
    a = expert.act(obs)
    assert a.shape == (2,) and np.all(np.abs(a) <= 1)
    expert.reset()
    env.close()


def test_training_episode_seeds() -> None:
    assert train_episode_seed(0, 0) == 2000 and train_episode_seed(2, 7) == 2_002_007


@pytest.mark.parametrize("algo", ["sac", "qsm"])
def test_kill_and_resume_is_bit_exact(algo: str, tmp_path: Path) -> None:
    total, cut = 260, 171  # the cut is after learning starts and inside an episode
    a, b = tmp_path / "a", tmp_path / "b"
    train(spec(algo, total, eval_every=100), a, progress=False)
    train(spec(algo, cut, eval_every=100), b, progress=False)
    mid = ckpt(b)
    assert mid["loop"]["env_steps"] == cut and mid["loop"]["ep_len"] > 0  # mid-episode
    # a real kill leaves rows written after the checkpoint: they must not survive the resume
    with open(b / "progress.csv", "a") as f:
        f.write("999,999,999,junk\n")
    res = train(spec(algo, total, eval_every=100), b, resume=True, progress=False)
    assert res["resumed_from"] == cut and res["env_steps"] == total
    assert_same_state(ckpt(a), ckpt(b))
    assert rows(a / "progress.csv") == rows(b / "progress.csv")
    ev_a, ev_b = rows(a / "eval.csv", ("wall_s", "eval_s")), rows(b / "eval.csv", ("wall_s", "eval_s"))
    assert [r["env_steps"] for r in ev_b] == ["100", str(cut), "200", "260"]  # + B's end-of-session
    assert ev_a == [r for r in ev_b if r["env_steps"] != str(cut)]
    cfg = json.loads((b / "config.json").read_text())
    assert cfg["steps"] == total and cfg["resumes"][0]["from_env_steps"] == cut
    # not vacuous: training between the cut and the end changed the parameters
    fa, fm = flat(ckpt(a)["agent"]), flat(mid["agent"])
    assert not all(torch.equal(fa[k], fm[k]) for k in fa if isinstance(fa[k], torch.Tensor))


def test_resume_errors(tmp_path: Path) -> None:
    run = tmp_path / "run"
    train(spec("sac", 120), run, progress=False)
    with pytest.raises(RunDirError, match="already holds a run"):
        train(spec("sac", 120), run, progress=False)
    with pytest.raises(ConfigMismatchError, match="seed: run has 3, requested 4"):
        train(spec("sac", 200, seed=4), run, resume=True, progress=False)
    with pytest.raises(ConfigMismatchError, match="algo"):
        train(spec("qsm", 200), run, resume=True, progress=False)
    with pytest.raises(ConfigMismatchError, match="hparams.batch_size"):
        train(spec("sac", 200, overrides=TINY["sac"] | {"batch_size": 16}), run, resume=True,
              progress=False)  # fmt: skip
    with pytest.raises(ConfigMismatchError, match="task"):
        train(spec("sac", 200, task="Circle15"), run, resume=True, progress=False)
    good = (run / "checkpoint.pt").read_bytes()
    (run / "checkpoint.pt").write_bytes(good[: len(good) // 2])  # killed mid-copy, disk full...
    with pytest.raises(CheckpointError, match="corrupt"):
        train(spec("sac", 200), run, resume=True, progress=False)
    torch.save({"state_dict": {"w": torch.zeros(2)}}, run / "checkpoint.pt")  # someone else's
    with pytest.raises(CheckpointError, match="foreign"):
        train(spec("sac", 200), run, resume=True, progress=False)
    with pytest.raises(CheckpointError, match="foreign"):
        load_expert(run / "checkpoint.pt")
    # a checkpoint of another run copied into this directory
    other = tmp_path / "other"
    train(spec("sac", 120, seed=5), other, progress=False)
    (run / "checkpoint.pt").write_bytes((other / "checkpoint.pt").read_bytes())
    with pytest.raises(ConfigMismatchError, match="checkpoint.pt differs"):
        train(spec("sac", 200), run, resume=True, progress=False)
    # the CLI turns them into one line on stderr and exit code 2
    assert main(["pretrain", "--algo", "sac", "--seed", "3", "--steps", "200", "--out", str(run),
                 "--resume", "--no-progress"]) == 2  # fmt: skip


def test_override_validation() -> None:
    assert parse_overrides("sac", ["batch_size=32", "hidden=[8, 8]", "tau=1"]) == {
        "batch_size": 32, "hidden": [8, 8], "tau": 1.0}  # fmt: skip
    assert parse_overrides("qsm", ["beta_schedule=vp"]) == {"beta_schedule": "vp"}
    with pytest.raises(ValueError, match="unknown sac hyperparameter 'batchsize'"):
        parse_overrides("sac", ["batchsize=32"])
    with pytest.raises(ValueError, match="expected int"):
        parse_overrides("sac", ["batch_size=3.5"])
    with pytest.raises(ValueError, match="not key=value"):
        parse_overrides("sac", ["batch_size"])


def test_warmup_plays_the_orca_demonstrator_and_shaping_rewards_progress(tmp_path: Path) -> None:
    """The replay's warm-up actions are ORCA's (0.15 m safety) and its rewards carry exactly
    F = c * (d_goal(s) - d_goal(s')) on top of the env's eq. (1) reward."""
    from socnav_mj.pipeline.pretrain import goal_distance
    from socnav_mj.policies import make_policy

    out = tmp_path / "run"
    coef = 0.1
    train(spec("sac", 60, overrides=TINY["sac"] | {"warmup_policy": "orca_il",
                                                 "progress_shaping": coef}), out, progress=False)
    rep = ckpt(out)["replay"]
    env = make_env("Square30", "holonomic")
    orca = make_policy("orca_il", env)
    obs, _ = env.reset(seed=train_episode_seed(3, 0))
    shaped_total, env_return = 0.0, 0.0
    for i in range(60):
        action = orca.act(obs)
        assert np.array_equal(rep["action"][i].numpy(), action), i
        nxt, r, term, trunc, _ = env.step(action)
        expected = r + coef * (goal_distance(obs) - goal_distance(nxt))
        assert rep["reward"][i].item() == pytest.approx(expected, abs=1e-6), i
        shaped_total += expected - r
        env_return += r
        obs = nxt
        assert not (term or trunc)  # the 60 steps stay inside the first episode
    # the terms telescope to c * (d_0 - d_60), and the robot moved, so they are not zero
    d0 = goal_distance(env.reset(seed=train_episode_seed(3, 0))[0])
    assert shaped_total == pytest.approx(coef * (d0 - goal_distance(obs)), abs=1e-5)
    assert abs(shaped_total) > 0.01
    env.close()
    # the logged return of the episode in progress is eq. (1)'s, unshaped
    assert ckpt(out)["loop"]["ep_return"] == pytest.approx(env_return, abs=1e-9)


def test_random_warmup_and_no_shaping_restore_cleanrl(tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(spec("sac", 40, overrides=TINY["sac"] | {"warmup_policy": "random",
                                                 "progress_shaping": 0.0}), out, progress=False)
    rep = ckpt(out)["replay"]
    env = make_env("Square30", "holonomic")
    obs, _ = env.reset(seed=train_episode_seed(3, 0))
    rewards = []
    for i in range(40):
        obs, r, term, trunc, _ = env.step(rep["action"][i].numpy())
        rewards.append(r)
        if term or trunc:
            break
    env.close()
    n = len(rewards)
    assert np.allclose(rep["reward"][:n].numpy(), rewards)
    acts = rep["action"][:n].numpy()
    assert acts.std() > 0.3  # uniform in [-1, 1] (std 0.58), not a policy's smooth commands


@pytest.mark.parametrize("bad", [{"warmup_policy": "teleport"}, {"progress_shaping": -0.1}])
def test_bad_warmup_or_shaping_is_named(bad: dict, tmp_path: Path) -> None:
    from socnav_mj.pipeline.common import PipelineError

    with pytest.raises(PipelineError, match=next(iter(bad))):
        train(spec("sac", 10, overrides=TINY["sac"] | bad), tmp_path / "x", progress=False)
