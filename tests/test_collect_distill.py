"""collect (success-only datasets, metadata, validation, resume), distill (loss, round trip, resume) and
build-base (chaining, clear failures). Stand-in experts: the ORCA/straight reference policies on a
5-pedestrian Circle15, where ORCA succeeds in some episodes and fails in others."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from socnav_mj.eval import TEST_SEEDS, VAL_SEEDS, run_episode
from socnav_mj.pipeline import build_base as bb
from socnav_mj.pipeline.collect import (
    DATASET_FORMAT,
    CollectSpec,
    Expert,
    _env_factory,
    collect,
    collect_seed,
    load_dataset,
    resolve_expert,
)
from socnav_mj.pipeline.collect import register as register_collect
from socnav_mj.pipeline.common import ConfigMismatchError, PipelineError, RunDirError
from socnav_mj.pipeline.distill import DistillSpec, distill, load_pool
from socnav_mj.pipeline.distill import register as register_distill
from socnav_mj.policies import load_base_policy
from socnav_mj.tasknames import canonical_task

torch.set_num_threads(1)
SMALL = dict(task="Circle15", robot="holonomic", num_pedestrians=5)
ORCA_EPISODES = 36  # enough successes (>= 10) for a held-out split


def _spec(**kw) -> CollectSpec:
    return CollectSpec(**{**SMALL, "episodes": 16, "num_envs": 3, "shard_size": 6, **kw})


class Still:
    """A stand-in expert that never moves, so it never succeeds (whatever the crowd does)."""

    def act(self, obs: dict) -> np.ndarray:
        return np.zeros(2, np.float32)


def _experts(spec: CollectSpec, names=("orca",)) -> list[Expert]:
    env = _env_factory(spec)()
    try:
        return [resolve_expert(f"ref:{n}", env) for n in names]
    finally:
        env.close()


@pytest.fixture(scope="module")
def orca_data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("data") / "orca"
    spec = _spec(episodes=ORCA_EPISODES)
    collect(_experts(spec), out, spec, progress=False)
    ds = out / "dataset.npz"
    assert load_dataset(ds).arrays["ep_kept"].sum() >= 10, "distill holds out episodes from 10 on"
    return ds


# ------------------------------------------------------------------------------------- collect
def test_collect_keeps_only_successful_episodes(orca_data: Path) -> None:
    ds = load_dataset(orca_data)
    a = ds.arrays
    assert 0 < a["ep_success"].sum() < len(a["ep_success"]), "need a task where some episodes fail"
    np.testing.assert_array_equal(a["ep_kept"], a["ep_success"])
    assert ds.steps == int(a["ep_steps"][a["ep_success"]].sum())
    assert set(np.unique(a["episode"])) == set(np.flatnonzero(a["ep_success"]))
    # independent replay with the evaluation rollout: kept seeds succeed, dropped seeds do not
    env = _env_factory(_spec())()
    from socnav_mj.policies import make_policy

    orca = make_policy("orca", env)
    for seed, success in list(zip(a["ep_seed"], a["ep_success"], strict=True))[:8]:
        assert run_episode(env, orca, int(seed)).success == bool(success)
    # the stored actions are the expert's actions on the stored observations
    first = int(np.flatnonzero(a["ep_kept"])[0])
    rows = np.flatnonzero(a["episode"] == first)
    for r in rows[:5]:
        obs = {k: a[k][r] for k in ("robot", "pedestrians", "mask")}
        np.testing.assert_array_equal(orca.act(obs), a["action"][r])
    env.close()


def test_collect_metadata_and_seeds(orca_data: Path) -> None:
    ds = load_dataset(orca_data)
    m, a = ds.metadata, ds.arrays
    assert (m["task"], m["robot"], m["seed"], m["episodes_per_expert"]) == (canonical_task("Circle15"), "holonomic", 0, ORCA_EPISODES)
    (e,) = m["experts"]
    assert (e["path"], e["kind"], e["tried"], e["kept"]) == ("ref:orca", "reference", ORCA_EPISODES, int(a["ep_kept"].sum()))
    assert {"torch", "numpy", "mujoco", "navground"} <= set(m["versions"])
    assert a["ep_seed"].tolist() == [collect_seed(0, i) for i in range(ORCA_EPISODES)]
    assert not set(a["ep_seed"].tolist()) & (set(TEST_SEEDS) | set(VAL_SEEDS))
    assert collect_seed(0, 0) > 2000 + 10 * 1_000_000  # beyond pretrain's training cases of seeds < 10


def test_collect_is_independent_of_lanes_and_shards(tmp_path: Path) -> None:
    a1 = tmp_path / "a"
    a2 = tmp_path / "b"
    s1, s2 = _spec(num_envs=1, shard_size=16), _spec(num_envs=4, shard_size=5)
    collect(_experts(s1, ("orca", "straight")), a1, s1, progress=False)
    collect(_experts(s2, ("orca", "straight")), a2, s2, progress=False)
    d1, d2 = load_dataset(a1).arrays, load_dataset(a2).arrays
    for k in d1:
        np.testing.assert_array_equal(d1[k], d2[k], err_msg=k)
    assert d1["ep_expert"].tolist() == [0] * 16 + [1] * 16


def test_collect_resumes_after_a_crash(tmp_path: Path) -> None:
    spec = _spec()
    ref = tmp_path / "ref"
    collect(_experts(spec), ref, spec, progress=False)

    class Boom(RuntimeError):
        pass

    crashing = _experts(spec)[0]
    starts = {"n": 0}
    act, reset = crashing.policy.act, getattr(crashing.policy, "reset", None)

    def counting_reset() -> None:  # Expert.reset calls it at every episode start
        starts["n"] += 1
        if callable(reset):
            reset()

    def flaky(obs):
        if starts["n"] > spec.shard_size + 1:  # inside the 2nd shard, whatever the episode lengths
            raise Boom
        return act(obs)

    crashing.policy.act, crashing.policy.reset = flaky, counting_reset
    out = tmp_path / "x"
    with pytest.raises(Boom):
        collect([crashing], out, spec, progress=False)
    parts = out / "parts"
    assert not (out / "dataset.npz").exists() and any(parts.glob("e00_s*.json")), \
        "finished shards must survive"
    before = sorted(p.name for p in parts.iterdir())
    with pytest.raises(RunDirError, match="already holds"):  # a fresh start over the shards
        collect(_experts(spec), out, spec, progress=False)
    assert sorted(p.name for p in parts.iterdir()) == before
    summary = collect(_experts(spec), out, spec, progress=False, resume=True)
    assert summary["env_steps_this_run"] < sum(load_dataset(ref).arrays["ep_steps"])  # shards reused
    assert not parts.exists() and (out / "manifest.json").is_file()
    assert sorted(p.name for p in out.iterdir()) == ["dataset.npz", "lock", "manifest.json"]
    r, x = load_dataset(ref).arrays, load_dataset(out).arrays
    for k in r:
        np.testing.assert_array_equal(r[k], x[k], err_msg=k)
    # a finished identical collect is reported, a different one refused
    assert collect(_experts(spec), out, spec, progress=False, resume=True)["already_complete"]
    other = dataclasses.replace(spec, seed=1, episodes=2)
    with pytest.raises(ConfigMismatchError, match=r"other experts/settings .*spec\.seed: run has 0"):
        collect(_experts(spec), out, other, progress=False, resume=True)
    with pytest.raises(RunDirError, match="already holds"):
        collect(_experts(spec), out, other, progress=False)
    np.testing.assert_array_equal(load_dataset(out).arrays["ep_seed"], r["ep_seed"])  # untouched
    # --force discards the folder's collect and starts afresh
    assert collect(_experts(spec), out, other, progress=False, force=True)["episodes_tried"] == 2
    assert load_dataset(out).metadata["seed"] == 1


def test_collect_refuses_a_file_name_and_a_foreign_folder(tmp_path: Path) -> None:
    spec = _spec(episodes=2)
    with pytest.raises(ValueError, match="drop the .npz"):  # the former form of --out
        collect(_experts(spec), tmp_path / "d.npz", spec, progress=False)
    assert not (tmp_path / "d.npz").exists()
    other = tmp_path / "pretrain_run"
    other.mkdir()
    (other / "config.json").write_text("{}")
    for force in (False, True):
        with pytest.raises(RunDirError, match=r"not a collect's \(config.json\)"):
            collect(_experts(spec), other, spec, progress=False, force=force)
    assert sorted(p.name for p in other.iterdir()) == ["config.json", "lock"]
    with pytest.raises(RunDirError, match="no checkpoint manifest.json"):
        collect(_experts(spec), tmp_path / "fresh", spec, progress=False, resume=True)
    assert sorted(p.name for p in (tmp_path / "fresh").iterdir()) == ["lock"]
    with pytest.raises(FileNotFoundError, match="not a collect run folder"):
        load_dataset(other)


def _tamper(src: Path, dst: Path, **changes) -> Path:
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    np.savez_compressed(dst, **arrays)
    return dst


def test_load_dataset_rejects_bad_files(orca_data: Path, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_dataset(tmp_path / "missing.npz")
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(orca_data.read_bytes()[: orca_data.stat().st_size // 2])
    with pytest.raises(ValueError, match="corrupt or unreadable"):
        load_dataset(trunc)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(ValueError, match="corrupt or unreadable"):
        load_dataset(garbage)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, obs=np.zeros((3, 4)), actions=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="not a socnav_mj dataset"):
        load_dataset(foreign)
    with pytest.raises(ValueError, match="not a socnav_mj dataset"):
        load_dataset(_tamper(orca_data, tmp_path / "fmt.npz", format=np.array("other.format")))
    a = load_dataset(orca_data).arrays
    nan_act = a["action"].copy()
    nan_act[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        load_dataset(_tamper(orca_data, tmp_path / "nan.npz", action=nan_act))
    with pytest.raises(ValueError, match="dtype"):
        load_dataset(_tamper(orca_data, tmp_path / "dt.npz", robot=a["robot"].astype(np.float64)))
    with pytest.raises(ValueError, match="shape"):
        load_dataset(_tamper(orca_data, tmp_path / "sh.npz", action=a["action"][:-1]))
    with pytest.raises(ValueError, match="outside"):
        load_dataset(_tamper(orca_data, tmp_path / "big.npz", action=a["action"] * 3 + 1))
    with pytest.raises(ValueError, match="not a successful"):
        load_dataset(_tamper(orca_data, tmp_path / "kept.npz", ep_success=np.zeros_like(a["ep_success"])))
    with pytest.raises(ValueError, match="missing arrays"):
        with np.load(orca_data, allow_pickle=False) as z:
            keep = {k: z[k] for k in z.files if k != "mask"}
        np.savez(tmp_path / "nomask.npz", **keep)
        load_dataset(tmp_path / "nomask.npz")
    with pytest.raises(ValueError, match="metadata is not JSON"):
        load_dataset(_tamper(orca_data, tmp_path / "meta.npz", metadata=np.array("{oops")))
    with zipfile.ZipFile(orca_data) as zf:
        assert {"format.npy", "metadata.npy", "robot.npy"} <= set(zf.namelist())
    assert str(np.load(orca_data)["format"]) == DATASET_FORMAT


def test_collect_with_a_real_expert_checkpoint(tmp_path: Path) -> None:
    """A pretrain `expert.pt` goes through load_expert, batched acting and per-shard RNG seeding."""
    from socnav_mj.algos.qsm import QSMAgent, QSMConfig
    from socnav_mj.pipeline import pretrain

    cfg = QSMConfig.from_toml(actor_hidden=[16], critic_hidden=[16], embed_dim=8)
    agent = QSMAgent(cfg, seed=0)
    path = tmp_path / "expert.pt"
    torch.save({"format": pretrain.EXPERT_FORMAT, "algo": "qsm", "task": "Square30", "robot": "holonomic",
                "seed": 0, "env_steps": 0, "updates": 0, "hparams": dataclasses.asdict(cfg),
                "actor": pretrain.actor_module(agent).state_dict()}, path)
    spec = _spec(episodes=6, shard_size=3)
    e1, e2 = resolve_expert(str(tmp_path)), resolve_expert(str(path))
    assert e1.kind == "expert" and e1.sha256 and e1.sha256 == e2.sha256
    s1 = collect([e1], tmp_path / "a", spec, progress=False)
    collect([e2], tmp_path / "b", spec, progress=False)
    assert e1._batched is True  # QSM acts on the stacked lanes
    a, b = load_dataset(tmp_path / "a").arrays, load_dataset(tmp_path / "b").arrays
    assert s1["experts"][0]["sha256"] == e1.sha256 and s1["episodes_tried"] == 6
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)  # stochastic DDPM, reproducible data


# ------------------------------------------------------------------------------------- distill
TINY = dict(batch=32, warmup=10, checkpoint_every=20, log_every=5, embed_dim=8, hidden_dim=32,
            num_layers=2, val_fraction=0.1)


def test_distill_lowers_loss_and_round_trips(orca_data: Path, tmp_path: Path) -> None:
    spec = DistillSpec(steps=150, lr=2e-3, **TINY)
    out = tmp_path / "run" / "base.pt"
    res = distill([orca_data], tmp_path / "run", spec, progress=False, command=["x"])
    assert res["complete"] and res["weights"] == "ema" and res["out"] == str(out)
    assert res["loss_final"] < 0.8 * res["loss_first"], res
    policy = load_base_policy(out)
    assert policy.checksum() == res["checksum"]
    assert policy.policy.encoder_config["embed_dim"] == 8
    meta = policy.metadata
    assert meta["datasets"][0]["path"] == str(orca_data) and meta["steps"] == 150
    assert meta["command"] == ["x"] and "torch" in meta["versions"]
    assert meta["training_loss"]["final"] == pytest.approx(res["loss_final"])
    rows = (tmp_path / "run" / "loss.csv").read_text().strip().splitlines()
    assert rows[0] == "step,loss,lr,ema_decay,wall_s" and len(rows) == 1 + 150 // 5
    obs = {k: v[0] for k, v in load_dataset(orca_data).obs().items()}
    assert policy.act(obs, noise=np.zeros(2)).shape == (2,)


def test_distill_pools_datasets_and_refuses_a_foreign_file(orca_data: Path, tmp_path: Path) -> None:
    spec = _spec(episodes=8, num_pedestrians=3)
    other = tmp_path / "other"
    collect(_experts(spec), other, spec, progress=False)
    res = distill([orca_data, other], tmp_path / "r", DistillSpec(steps=4, **TINY),
                  progress=False)  # a dataset file and a collect run folder
    n = load_dataset(orca_data).steps + load_dataset(other).steps
    assert res["train_rows"] + res["val_rows"] == n  # 5- and 3-slot data pooled (padded)
    np.savez(tmp_path / "foreign.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not a socnav_mj dataset"):
        distill([tmp_path / "foreign.npz"], tmp_path / "r2", DistillSpec(steps=2))
    assert not (tmp_path / "r2").exists()  # refused before anything was written


def test_distill_resume_continues_identically(orca_data: Path, tmp_path: Path) -> None:
    spec = DistillSpec(steps=24, **{**TINY, "checkpoint_every": 5})
    full = distill([orca_data], tmp_path / "full", spec, progress=False)
    part = distill([orca_data], tmp_path / "part", spec, progress=False, stop_after=13)
    assert not part["complete"] and not (tmp_path / "part" / "base.pt").exists()
    with pytest.raises(PipelineError, match="--resume"):
        distill([orca_data], tmp_path / "part", spec, progress=False)
    done = distill([orca_data], tmp_path / "part", spec, progress=False, resume=True)
    assert done["resumed_from"] == 13 and done["checksum"] == full["checksum"]
    lines = {run: {n: (tmp_path / run / n).read_text().splitlines() for n in ("loss.csv", "val.csv")}
             for run in ("full", "part")}  # fmt: skip
    strip_wall = [[r.rsplit(",", 1)[0] for r in lines[run]["loss.csv"]] for run in ("full", "part")]
    assert strip_wall[0] == strip_wall[1]  # same losses, lr and EMA decay at every logged step
    val_full, val_part = lines["full"]["val.csv"], lines["part"]["val.csv"]
    assert [r for r in val_part if not r.startswith("13,")] == val_full  # + the row of the "kill"
    assert val_full[1].split(",")[1] != ""  # held-out losses are logged
    with pytest.raises(PipelineError, match="config.json differs"):
        distill([orca_data], tmp_path / "part", dataclasses.replace(spec, lr=1e-2), resume=True,
                progress=False)



def test_mirror_pool_adds_each_row_reflected_in_its_own_split(orca_data: Path, tmp_path: Path) -> None:
    plain = load_pool([orca_data], 0.2, seed=0)
    mirrored = load_pool([orca_data], 0.2, seed=0, mirror=True)
    n = plain.action.shape[0]
    assert mirrored.action.shape[0] == 2 * n and plain.val_rows.numel() > 0
    torch.testing.assert_close(mirrored.action[n:, 0], plain.action[:, 0])
    torch.testing.assert_close(mirrored.action[n:, 1], -plain.action[:, 1])
    torch.testing.assert_close(mirrored.obs["pedestrians"][n:, :, 1], -plain.obs["pedestrians"][:, :, 1])
    torch.testing.assert_close(mirrored.obs["robot"][n:, [0, 3]], plain.obs["robot"][:, [0, 3]])
    torch.testing.assert_close(mirrored.obs["robot"][n:, [1, 2, 4]], -plain.obs["robot"][:, [1, 2, 4]])
    assert torch.equal(mirrored.train_rows, torch.cat([plain.train_rows, plain.train_rows + n]))
    assert torch.equal(mirrored.val_rows, torch.cat([plain.val_rows, plain.val_rows + n]))
    # a mirrored run says so in its config; a plain run's config has no "mirror" key (older runs resume)
    tiny = {**TINY, "val_fraction": 0.2}
    for flag in (False, True):
        distill([orca_data], tmp_path / f"m{flag}", DistillSpec(steps=2, mirror=flag, **tiny),
                progress=False)  # fmt: skip
    spec_false = json.loads((tmp_path / "mFalse" / "config.json").read_text())["spec"]
    spec_true = json.loads((tmp_path / "mTrue" / "config.json").read_text())["spec"]
    assert "mirror" not in spec_false and spec_true["mirror"] is True
    assert load_base_policy(tmp_path / "mTrue" / "base.pt").metadata["train_rows"] == 2 * plain.train_rows.numel()


# ------------------------------------------------------------------------------------- CLI
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="socnav-mj")
    sub = parser.add_subparsers(dest="command", required=True)
    for register in (register_collect, register_distill, bb.register):
        register(sub)
    return parser


def test_cli_collect_and_distill_print_one_json_object(tmp_path: Path, capsys) -> None:
    data, run = tmp_path / "d", tmp_path / "run"
    ckpt = run / "base.pt"
    args = _parser().parse_args(["collect", "--expert", "ref:orca", "--task", "Circle15",
                                 "--num-pedestrians", "5", "--episodes", "6", "--out", str(data),
                                 "--no-progress", "--json"])  # fmt: skip
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes_tried"] == 6 and out["experts"][0]["path"] == "ref:orca"
    assert out["out"] == str(data / "dataset.npz")
    args = _parser().parse_args(["distill", "--data", str(data), "--out", str(run), "--steps", "3",
                                 "--batch", "8", "--no-progress", "--json"])  # fmt: skip
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["complete"] and load_base_policy(ckpt).checksum() == out["checksum"]
    assert load_base_policy(ckpt).metadata["command"][:2] == ["socnav-mj", "distill"]
    assert "--hidden-dim" not in load_base_policy(ckpt).metadata["command"]  # defaults stay implicit
    # the recorded command is one of this CLI: it parses, naming the same data and folder
    again = _parser().parse_args(load_base_policy(ckpt).metadata["command"][1:])
    assert (again.data, again.out, again.steps) == ([str(data)], str(run), 3)
    wide = tmp_path / "wide"
    args = _parser().parse_args(["distill", "--data", str(data), "--out", str(wide), "--steps", "2",
                                 "--batch", "8", "--hidden-dim", "48",
                                 "--num-layers", "2", "--no-progress", "--json"])  # fmt: skip
    assert args.func(args) == 0
    capsys.readouterr()
    base = load_base_policy(wide / "base.pt")
    assert base.policy.config.hidden_dim == 48 and base.policy.config.num_layers == 2
    command = base.metadata["command"]
    assert command[command.index("--hidden-dim") + 1] == "48" and command[command.index("--num-layers") + 1] == "2"
    assert "--mirror" not in command
    args = _parser().parse_args(["distill", "--data", str(data), "--out", str(tmp_path / "m"), "--steps", "2",
                                 "--batch", "8", "--mirror", "--no-progress",
                                 "--json"])  # fmt: skip
    assert args.func(args) == 0
    capsys.readouterr()
    meta = load_base_policy(tmp_path / "m" / "base.pt").metadata
    assert "--mirror" in meta["command"] and meta["spec"]["mirror"] is True


def test_cli_distill_refuses_the_former_run_dir_and_file_forms(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as e:
        _parser().parse_args(["distill", "--data", "d", "--out", "b", "--steps", "2",
                              "--run-dir", str(tmp_path / "r")])  # fmt: skip
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--run-dir is gone" in err and f"--out {tmp_path / 'r'}" in err, err
    with pytest.raises(ValueError, match="drop the .pt"):
        distill([tmp_path / "none.npz"], tmp_path / "b.pt", DistillSpec(steps=2))
    assert not any(tmp_path.iterdir())


# ------------------------------------------------------------------------------------- build-base
def test_build_base_chains_existing_experts(tmp_path: Path, monkeypatch) -> None:
    experts = tmp_path / "experts"
    experts.mkdir()
    for s in (0, 1):
        (experts / f"qsm_s{s}.pt").write_bytes(b"stand-in %d" % s)
    spec = _spec()
    orca = _experts(spec)[0].policy

    def fake_resolve(path: str, env=None) -> Expert:  # ORCA stands in for the shipped experts
        return Expert(orca, path, "sha-" + Path(path).name, "reference", algo="orca")

    monkeypatch.setattr(bb, "resolve_expert", fake_resolve)
    parsed = _parser().parse_args(["build-base", "--algo", "qsm", "--out", "x", "--batch", "16"])
    res = bb.build_base("qsm", [0, 1], tmp_path / "build", task="Circle15", num_pedestrians=5,
                        episodes_collect=8, steps_distill=5, experts_dir=experts, num_envs=2,
                        distill_args=parsed, export=tmp_path / "ship" / "base.pt", progress=False)
    assert [e["source"] for e in res["experts"]] == ["existing", "existing"]
    build = tmp_path / "build"
    assert res["datasets"] == [str(build / "data" / f"qsm_s{s}" / "dataset.npz") for s in (0, 1)]
    base = load_base_policy(tmp_path / "ship" / "base.pt")
    assert base.checksum() == res["distill"]["checksum"]
    assert load_base_policy(build / "base.pt").checksum() == base.checksum()
    assert load_base_policy(build / "distill" / "base.pt").checksum() == base.checksum()
    # every stage records a command of this CLI that runs it alone into the same folder
    dcmd = _parser().parse_args(base.metadata["command"][1:])
    assert (dcmd.command, dcmd.out) == ("distill", str(build / "distill"))
    assert dcmd.data == [str(build / "data" / f"qsm_s{s}") for s in (0, 1)]
    ccmd = _parser().parse_args(load_dataset(dcmd.data[0]).metadata["command"][1:])
    assert (ccmd.command, ccmd.out, ccmd.num_pedestrians) == ("collect", dcmd.data[0], 5)
    # a rerun resumes every stage's folder: finished datasets are reported, distill is complete
    again = bb.build_base("qsm", [0, 1], build, task="Circle15", num_pedestrians=5,
                          episodes_collect=8, steps_distill=5, experts_dir=experts, num_envs=2,
                          distill_args=parsed, progress=False)  # fmt: skip
    assert again["distill"]["checksum"] == base.checksum() and again["datasets"] == res["datasets"]
    assert "--resume" in load_base_policy(build / "base.pt").metadata["command"]
    assert [d["path"] for d in base.metadata["datasets"]] == res["datasets"]
    assert json.loads((tmp_path / "ship" / "base.json").read_text())["checksum"] == base.checksum()
    assert json.loads((tmp_path / "build" / "build.json").read_text())["seeds"] == [0, 1]


def test_expert_paths_in_a_shipped_record_are_repo_relative(tmp_path: Path) -> None:
    from socnav_mj._paths import ASSETS_DIR

    inside = ASSETS_DIR / "policies" / "experts" / "qsm_s0.pt"
    assert bb.portable_path(inside) == "assets/policies/experts/qsm_s0.pt"
    assert bb.from_portable(bb.portable_path(inside)) == inside.resolve()
    outside = tmp_path / "qsm_s0.pt"  # outside the repository: kept as given (absolute)
    assert bb.portable_path(outside) == str(outside)
    assert bb.from_portable(bb.portable_path(outside)) == outside


def test_build_base_fails_clearly_when_it_must_train(tmp_path: Path, monkeypatch) -> None:
    with pytest.raises(PipelineError, match="--steps-pretrain"):
        bb.build_base("qsm", [7], tmp_path / "b", experts_dir=tmp_path, progress=False)
    monkeypatch.setitem(sys.modules, "socnav_mj.pipeline.pretrain", None)  # "not written yet"
    with pytest.raises(PipelineError, match="pretrain is not importable"):
        bb.build_base("qsm", [7], tmp_path / "b", experts_dir=tmp_path, steps_pretrain=10, progress=False)
    with pytest.raises(ValueError, match="distinct"):
        bb.build_base("qsm", [1, 1], tmp_path / "b", experts_dir=tmp_path, progress=False)


def test_experts_that_never_succeed_give_an_empty_dataset_and_a_clear_error(orca_data: Path,
                                                                             tmp_path: Path) -> None:
    spec = _spec(episodes=6)
    empty = tmp_path / "still"  # a robot that never moves never reaches its goal
    s = collect([Expert(Still(), "still", None, "object")], empty, spec, progress=False)
    assert (s["episodes_kept"], s["steps"]) == (0, 0) and load_dataset(empty).steps == 0
    with pytest.raises(PipelineError, match="no successful episode in any dataset"):
        distill([empty], tmp_path / "r1", DistillSpec(steps=2, **TINY))
    res = distill([orca_data, empty], tmp_path / "r2", DistillSpec(steps=2, **TINY),
                  progress=False)  # an expert without successes adds nothing
    assert res["train_rows"] + res["val_rows"] == load_dataset(orca_data).steps
    skipped = load_base_policy(tmp_path / "r2" / "base.pt").metadata["datasets"][1]
    assert skipped["path"] == str(empty / "dataset.npz") and skipped["steps"] == 0 and "skipped" in skipped


def test_build_base_stops_before_distill_when_no_episode_succeeded(tmp_path: Path, monkeypatch) -> None:
    experts = tmp_path / "experts"
    experts.mkdir()
    (experts / "qsm_s0.pt").write_bytes(b"stand-in")
    monkeypatch.setattr(bb, "resolve_expert",
                        lambda path, env=None: Expert(Still(), path, "sha", "reference", algo="still"))
    with pytest.raises(PipelineError, match=f"succeeded in 0 of 6 {canonical_task('Circle15')} episodes"):
        bb.build_base("qsm", [0], tmp_path / "build", task="Circle15", num_pedestrians=5,
                      episodes_collect=6, steps_distill=5, experts_dir=experts, progress=False)
    record = json.loads((tmp_path / "build" / "build.json").read_text())
    assert record["status"].startswith("failed") and not (tmp_path / "build" / "base.pt").exists()
