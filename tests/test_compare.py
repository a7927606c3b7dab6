"""`socnav-mj compare`: a tiny real grid (run, skip, resume), the orderings on hand-made logs, refusals."""

from __future__ import annotations

import csv
import json
import os
import time
from pathlib import Path

import pytest
import torch

from socnav_mj.cli import main as cli_main
from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy
from socnav_mj.nets import GraphEncoder
from socnav_mj.pipeline import adapt as adapt_mod
from socnav_mj.pipeline import compare as cmp
from socnav_mj.pipeline.adapt import AdaptSettings, adapt_seed
from socnav_mj.tasknames import canonical_task

TASK = canonical_task("Corridor5KeepRight")  # the recorded, versioned name the folders carry
TINY = {"learning_starts": 30, "batch_size": 16, "hidden": [16, 16], "embed_dim": 8}  # as test_adapt
SETS = [x for k, v in TINY.items() for x in ("--set", f"dsrl.{k}={v}".replace(" ", ""))]


def tiny_base(path: Path) -> None:
    """The toy base of tests/test_adapt.py (seconds per run instead of the shipped base's minutes)."""
    torch.manual_seed(0)
    enc = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 8, "heads": 2, "num_layers": 1}
    DiffusionPolicy(GraphEncoder(**enc), 16, DiffusionConfig(hidden_dim=32), encoder_config=enc).save(path)


def n_rows(path: Path) -> int:
    with open(path, newline="") as f:
        return sum(1 for _ in csv.DictReader(f))


# ---------------------------------------------------------------------------------------------------------
# a real tiny grid
# ---------------------------------------------------------------------------------------------------------
def test_grid_runs_resumes_and_then_skips(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = tmp_path / "base.pt"
    tiny_base(base)
    out = tmp_path / "grid"
    seed1 = out / "dsrl" / TASK / "seed_1"
    # seed 1 was interrupted: checkpoint after episode 2, a third row logged after it
    settings = AdaptSettings(task=TASK, method="dsrl", base=str(base), robot="holonomic", episodes=4,
                             overrides=dict(TINY), checkpoint_every=2, traj_window=2,
                             dynamics="nominal", update_schedule="episode")
    with pytest.raises(adapt_mod._SimulatedCrash):
        adapt_seed(settings, 1, seed1, progress=False, crash_after=3)
    assert n_rows(seed1 / "episodes.csv") == 3
    assert cmp.run_state(seed1, 4) == "resume"
    argv = ["compare", "--methods", "dsrl", "--tasks", TASK, "--seeds", "0", "1", "--episodes", "4",
            "--window", "2", "--robot", "holonomic", "--base", str(base), "--out", str(out),
            "--jobs", "2", "--no-progress", "--json", "--dynamics", "nominal",
            "--update-schedule", "episode", *SETS]
    assert cli_main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert sorted(e["run"] for e in result["finished"]) == [f"dsrl/{TASK}/seed_0", f"dsrl/{TASK}/seed_1"]
    assert result["skipped"] == [] and result["failed"] == []
    assert "--resume" in (out / "dsrl" / TASK / "seed_1.log").read_text().splitlines()[0]
    assert "--resume" not in (out / "dsrl" / TASK / "seed_0.log").read_text().splitlines()[0]
    config = json.loads((out / "dsrl" / TASK / "seed_0" / "config.json").read_text())
    assert config["method_config"]["hidden"] == [16, 16]  # the method-qualified --set reached adapt
    assert config["settings"]["dynamics"] == "nominal"  # and so did --dynamics, --update-schedule
    assert config["method_config"]["update_schedule"] == "episode"
    with open(seed1 / "episodes.csv", newline="") as f:  # the row after the checkpoint was redone once
        assert [r["episode"] for r in csv.DictReader(f)] == ["0", "1", "2", "3"]
    for name in ("per_eval_sim.png", "per_eval_sim.pdf", "summary.md", "summary.json",
                 "orderings.md", "orderings.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())["summary"]["dsrl"][TASK]
    assert summary["n_seeds"] == 2 and summary["windows"] == 2 and summary["final_episodes"] == [2, 3]
    assert summary["settings"]["dynamics"] == "nominal"  # what the runs recorded, in summary.json
    assert summary["settings"]["update_schedule"] == "episode"
    assert summary["settings"]["robot"] == "holonomic" and summary["settings"]["base"] == str(base)
    order = json.loads((out / "orderings.json").read_text())["orderings"][TASK]
    assert order["b"]["verdict"] == cmp.NOT_MEASURABLE and order["c"]["verdict"] == cmp.NOT_MEASURABLE

    # a second invocation finds both runs finished: nothing runs, no row is added
    before = {s: (out / "dsrl" / TASK / f"seed_{s}" / "episodes.csv").read_bytes() for s in (0, 1)}
    assert cli_main(argv) == 0
    again = json.loads(capsys.readouterr().out)
    assert sorted(e["run"] for e in again["skipped"]) == [f"dsrl/{TASK}/seed_0", f"dsrl/{TASK}/seed_1"]
    assert again["finished"] == []
    for s in (0, 1):
        assert (out / "dsrl" / TASK / f"seed_{s}" / "episodes.csv").read_bytes() == before[s]


def test_a_failed_run_is_reported_and_the_others_finish(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    base = tmp_path / "base.pt"
    tiny_base(base)
    out = tmp_path / "grid"
    broken = out / "dsrl" / TASK / "seed_1"
    broken.mkdir(parents=True)
    (broken / "checkpoint.pt").write_bytes(b"not a checkpoint")  # resumed, and adapt refuses it
    rc = cli_main(["compare", "--methods", "dsrl", "--tasks", TASK, "--seeds", "1", "0",
                   "--episodes", "2", "--window", "2", "--robot", "holonomic", "--base", str(base),
                   "--out", str(out), "--json", *SETS])
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert rc == 1
    # the progress bar (stderr) counts runs and the episodes logged: seed 0's 2 of the grid's 4
    assert "compare 2/2 runs" in captured.err and "2/4" in captured.err and "failed=1" in captured.err
    assert [e["run"] for e in result["failed"]] == [f"dsrl/{TASK}/seed_1"]
    assert result["failed"][0]["rc"] != 0 and result["failed"][0]["tail"]
    assert [e["run"] for e in result["finished"]] == [f"dsrl/{TASK}/seed_0"]  # ran after the failure
    assert json.loads((out / "summary.json").read_text())["summary"]["dsrl"][TASK]["seeds"] == [0]
    assert (broken / "checkpoint.pt").read_bytes() == b"not a checkpoint"


def test_orphan_is_reported_not_touched(tmp_path: Path) -> None:
    """Data without a checkpoint: no process starts, the folder stays as it was, the run is listed."""
    seed_dir = tmp_path / "dsrl" / TASK / "seed_0"
    seed_dir.mkdir(parents=True)
    (seed_dir / "episodes.csv").write_text("episode\n0\n")
    grid = cmp.Grid(["dsrl"], [TASK], [0], tmp_path, episodes=4)
    report = cmp.run_grid(grid, progress=False, poll_s=0.01)
    assert [e["run"] for e in report["orphans"]] == [f"dsrl/{TASK}/seed_0"]
    assert report["finished"] == report["failed"] == []
    assert sorted(p.name for p in seed_dir.iterdir()) == ["episodes.csv"]
    assert not (tmp_path / "dsrl" / TASK / "seed_0.log").exists()


def test_each_run_command_carries_the_grid_settings() -> None:
    """--dynamics, --update-schedule, --device and a method's preset go into its runs' adapt
    command, and nothing is added when they are not given."""
    grid = cmp.Grid(["dsrl", "residual"], [TASK], [0], Path("g"), episodes=2, robot="holonomic",
                    dynamics="heavy_payload", update_schedule="episode", device="cpu",
                    presets=cmp.parse_presets(["dsrl=paper_box"], ["dsrl", "residual"]))
    dsrl, residual = (grid.command(r, resume=False) for r in grid.runs())

    def flag(cmd: list[str], name: str) -> str | None:
        return cmd[cmd.index(name) + 1] if name in cmd else None

    assert flag(dsrl, "--preset") == "paper_box" and flag(residual, "--preset") is None
    for cmd in (dsrl, residual):
        assert flag(cmd, "--dynamics") == "heavy_payload" and flag(cmd, "--update-schedule") == "episode"
        assert flag(cmd, "--device") == "cpu" and flag(cmd, "--robot") == "holonomic"
    plain = cmp.Grid(["dsrl"], [TASK], [0], Path("g"), episodes=2)
    cmd = plain.command(plain.runs()[0], resume=True)
    assert cmd[-1] == "--resume"
    assert not {"--dynamics", "--update-schedule", "--device", "--preset", "--base"} & set(cmd)


def test_presets_apply_to_every_method_or_to_one() -> None:
    assert cmp.parse_presets(["paper_box"], ["dsrl", "dppo"]) == {"dsrl": "paper_box",
                                                                  "dppo": "paper_box"}
    assert cmp.parse_presets(["dsrl=paper_box"], ["dsrl", "dppo"]) == {"dsrl": "paper_box"}
    assert cmp.parse_presets([], ["dsrl"]) == {}
    for items, words in ((["ppo=x"], ["ppo", "--methods"]), (["dsrl="], ["METHOD=NAME"]),
                         (["dsrl=a", "dsrl=b"], ["two presets", "'a'", "'b'"])):
        with pytest.raises(cmp.CompareError) as e:
            cmp.parse_presets(items, ["dsrl", "dppo"])
        assert all(w in str(e.value) for w in words), e.value


def test_a_command_adapt_refuses_is_caught_before_any_run() -> None:
    """The first run's command goes through adapt's own parser (here a value validate never saw)."""
    grid = cmp.Grid(["dsrl"], [TASK], [0], Path("g"), episodes=2, update_schedule="sometimes")
    with pytest.raises(cmp.CompareError, match="adapt refuses.*--update-schedule.*sometimes"):
        cmp.check_command(grid)
    cmp.check_command(cmp.Grid(["dsrl"], [TASK], [0], Path("g"), episodes=2,
                               update_schedule="episode", presets={"dsrl": "paper_box"}))


def test_run_state_needs_a_checkpoint_newer_than_the_log(tmp_path: Path) -> None:
    d = tmp_path / "seed_0"
    assert cmp.run_state(d, 2) == "missing"
    d.mkdir()
    (d / "episodes.csv").write_text("episode\n0\n1\n")
    assert cmp.run_state(d, 2) == "orphan"
    (d / "checkpoint.pt").write_bytes(b"x")
    assert cmp.run_state(d, 2) == "finished"
    assert cmp.run_state(d, 3) == "resume"  # fewer rows than asked: continued
    later = time.time_ns() + 10**9  # a row logged after the last checkpoint: continued, not counted
    os.utime(d / "episodes.csv", ns=(later, later))
    assert cmp.run_state(d, 2) == "resume"


# ---------------------------------------------------------------------------------------------------------
# the orderings on hand-made logs (window 2, 4 windows, success = 1 everywhere unless dipped)
# ---------------------------------------------------------------------------------------------------------
EPISODES, WINDOW = 8, 2


def write_seed(out: Path, method: str, seed: int, fail: set[int] = frozenset(),
               slow: set[int] = frozenset(), task: str = TASK) -> None:
    """A finished seed folder whose adapted run fails exactly the episodes `fail` (the base none) and
    takes 2 s longer than the base (10 s) in the episodes `slow`."""
    d = out / method / task / f"seed_{seed}"
    d.mkdir(parents=True)
    cols = adapt_mod.EPISODE_COLUMNS
    for name, failed, late in (("episodes.csv", fail, slow), ("base_episodes.csv", set(), set())):
        with open(d / name, "w", newline="") as f:
            w = csv.DictWriter(f, cols)
            w.writeheader()
            for e in range(EPISODES):
                ok = e not in failed
                w.writerow({c: 0 for c in cols} | {
                    "episode": e, "success": int(ok), "collision": int(not ok),
                    "nav_time": (12.0 if e in late else 10.0) if ok else "", "return": 1.0 if ok else -1.0, "steps": 40})
    (d / "config.json").write_text(json.dumps({"settings": {"episodes": EPISODES},
                                               "base_checksum": "0" * 64}))
    (d / "checkpoint.pt").write_bytes(b"")  # written after the logs: a finished run


def analyse(out: Path, *methods: str) -> dict:
    cmp.write_outputs(out, list(methods), [TASK], [0, 1], WINDOW, EPISODES)
    return json.loads((out / "orderings.json").read_text())["orderings"][TASK]


def test_orderings_hold_as_the_paper_reads_them(tmp_path: Path) -> None:
    for s in (0, 1):
        write_seed(tmp_path, "dsrl", s)
        write_seed(tmp_path, "dppo", s, fail={6, 7})  # continuous: the last window at 0 %
    write_seed(tmp_path, "residual", 0, fail={2, 3})  # temporary: one seed, window 2..3
    write_seed(tmp_path, "residual", 1, slow={4, 5})  # +2 s in window 4..5: +1 s seed mean
    write_seed(tmp_path, "policy_decorator", 0)
    write_seed(tmp_path, "policy_decorator", 1, fail={0, 2, 4, 6})  # 50 % in every window
    r = analyse(tmp_path, "dsrl", "residual", "policy_decorator", "dppo")
    assert r["a"]["verdict"] == cmp.HELD and r["a"]["dsrl_worst"] == 0.0
    assert r["b"]["verdict"] == cmp.HELD
    res = r["b"]["methods"]["residual"]
    assert res["verdict"] == cmp.HELD and res["worst"] == pytest.approx(-0.5)
    assert res["episodes"] == [2, 3] and res["worst_single_seed"] == -1.0 and res["worst_seed"] == 0
    assert r["b"]["methods"]["dppo"]["episodes"] == [6, 7]
    assert res["worst_nav_time"] == pytest.approx(1.0) and res["worst_nav_time_episodes"] == [4, 5]
    assert r["c"]["verdict"] == cmp.HELD
    assert r["c"]["final_std"]["policy_decorator"] > r["c"]["final_std"]["dsrl"] == 0.0
    summary = json.loads((tmp_path / "summary.json").read_text())["summary"]
    assert summary["dppo"][TASK]["final"]["success_rate"]["mean"] == -1.0
    assert "| dppo | 2 | 6–7 | -100.0 ± 0.0 |" in (tmp_path / "summary.md").read_text()


def test_ordering_a_fails_and_b_then_needs_a_deeper_dip(tmp_path: Path) -> None:
    for s in (0, 1):
        write_seed(tmp_path, "dsrl", s, fail={2, 3})  # DSRL itself drops 100 points in window 2..3
        write_seed(tmp_path, "residual", s, fail={2})  # -50 points: below -5, but not below DSRL
        write_seed(tmp_path, "dppo", s, fail={2, 3})  # as deep as DSRL: not below it
    r = analyse(tmp_path, "dsrl", "residual", "dppo")
    assert r["a"]["verdict"] == cmp.NOT_HELD and r["a"]["dsrl_worst"] == -1.0
    assert r["a"]["episodes"] == [2, 3]
    assert r["b"]["methods"]["residual"]["verdict"] == cmp.NOT_HELD
    assert r["b"]["methods"]["dppo"]["verdict"] == cmp.NOT_HELD
    assert r["b"]["verdict"] == cmp.NOT_HELD
    assert r["c"]["verdict"] == cmp.NOT_MEASURABLE and "policy_decorator" in r["c"]["why"]
    assert "did not hold" in (tmp_path / "orderings.md").read_text()


def test_spread_needs_two_seeds_and_missing_methods_are_not_measurable(tmp_path: Path) -> None:
    write_seed(tmp_path, "dsrl", 0)
    write_seed(tmp_path, "policy_decorator", 0, fail={0})
    r = analyse(tmp_path, "dsrl", "policy_decorator", "residual")  # seed 1 missing everywhere
    assert r["a"]["verdict"] == cmp.HELD
    assert r["c"]["verdict"] == cmp.NOT_MEASURABLE and "2 seeds" in r["c"]["why"]
    assert r["b"]["verdict"] == cmp.NOT_MEASURABLE
    assert r["b"]["methods"]["residual"]["verdict"] == cmp.NOT_MEASURABLE
    notes = json.loads((tmp_path / "orderings.json").read_text())["notes"]
    assert any("residual" in n for n in notes) and any("seeds [1]" in n for n in notes)


def test_spread_smaller_than_dsrl_does_not_hold(tmp_path: Path) -> None:
    write_seed(tmp_path, "dsrl", 0)
    write_seed(tmp_path, "dsrl", 1, fail={0, 2, 4, 6})
    for s in (0, 1):
        write_seed(tmp_path, "policy_decorator", s)
    r = analyse(tmp_path, "dsrl", "policy_decorator")
    assert r["c"]["verdict"] == cmp.NOT_HELD


# ---------------------------------------------------------------------------------------------------------
# refusals before anything is written
# ---------------------------------------------------------------------------------------------------------
def test_bad_method_is_refused_before_anything_is_written(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "grid"
    rc = cli_main(["compare", "--methods", "dsrl", "not_a_method", "--tasks", TASK, "--episodes", "2",
                   "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "not_a_method" in err and "dsrl" in err and "registered" in err
    assert not out.exists()


@pytest.mark.parametrize("bad, words", [
    (["--tasks", "NoSuchTask"], ["NoSuchTask", "known tasks", "Corridor5KeepRight"]),
    (["--tasks", TASK, "--set", "noise_bound=3.0"], ["METHOD.KEY=VALUE"]),
    (["--tasks", TASK, "--set", "dppo.clip=0.2"], ["dppo", "--methods"]),
    (["--tasks", TASK, "--set", "dsrl.no_such_key=1"], ["no_such_key"]),
    (["--tasks", TASK, "--preset", "no_such_preset"], ["dsrl", "no_such_preset", "paper_box"]),
    (["--tasks", TASK, "--update-schedule", "sometimes"], ["update_schedule", "step", "episode"]),
    (["--tasks", TASK, "--dynamics", "no_such_profile"], ["no_such_profile"]),
    (["--tasks", TASK, "--max-retries", "2"], ["--max-retries", "--backend ray"]),
    (["--tasks", TASK, "--address", "auto", "--ray-gpus-per-run", "1"],
     ["--address", "--ray-gpus-per-run", "--backend ray"]),
])
def test_bad_task_or_override_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                         bad: list[str], words: list[str]) -> None:
    out = tmp_path / "grid"
    rc = cli_main(["compare", "--methods", "dsrl", "--episodes", "2", "--out", str(out),
                   "--no-progress", *bad])
    err = capsys.readouterr().err
    assert rc == 2 and all(w in err for w in words), err
    assert not out.exists()


def test_analyse_only_on_an_empty_folder_is_a_clear_error(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["compare", "--methods", "dsrl", "--tasks", TASK, "--analyse-only", "--no-progress"]
    assert cli_main([*argv, "--out", str(tmp_path / "nowhere")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert cli_main([*argv, "--out", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert "no finished run" in err and "dsrl" in err
    assert list((tmp_path / "empty").iterdir()) == []


def test_analyse_only_reads_finished_runs_and_notes_the_rest(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for s in (0, 1):
        write_seed(tmp_path, "dsrl", s)
    write_seed(tmp_path, "residual", 0, fail={0, 1})
    unfinished = tmp_path / "residual" / TASK / "seed_1"
    write_seed(tmp_path, "residual", 1)
    (unfinished / "checkpoint.pt").unlink()  # logs without a checkpoint: not read
    rc = cli_main(["compare", "--methods", "dsrl", "residual", "policy_decorator", "--tasks", TASK,
                   "--seeds", "0", "1", "--window", str(WINDOW), "--out", str(tmp_path),
                   "--analyse-only", "--json"])
    result = json.loads(capsys.readouterr().out)
    assert rc == 0 and "finished" not in result  # nothing was run
    assert any("residual" in n and "seeds [1]" in n for n in result["notes"])
    assert any("policy_decorator" in n for n in result["notes"])
    summary = json.loads((tmp_path / "summary.json").read_text())["summary"]
    assert summary["residual"][TASK]["seeds"] == [0] and summary["policy_decorator"] == {}
    assert result["orderings"][TASK]["b"]["methods"]["residual"]["worst"] == -1.0


def test_comparison_from_committed_logs_reproduces_the_committed_tables(tmp_path):
    """experiments/compare_from_logs.py on the keep-right logs in results/ writes the committed tables,
    with DSRL's logs taken from either of the two commands that made them (the same runs)."""
    import runpy

    root = Path(__file__).resolve().parents[1]
    logs = root / "results/compare/corridor5_keep_right_v0_200ep/logs"
    dsrl_elsewhere = root / "results/dsrl/qsm_base_noise_bound_1/logs/Corridor5KeepRight"
    for name, dsrl in (("grid", f"{logs}/dsrl_"), ("dsrl_run", f"{dsrl_elsewhere}/")):
        out = tmp_path / name
        argv = ["--episodes", "200", "--window", "50", "--out", str(out),
                "--source", f"dsrl/Corridor5KeepRight-v0={dsrl}"]
        argv += [x for m in ("residual", "policy_decorator", "dppo")
                 for x in ("--source", f"{m}/Corridor5KeepRight-v0={logs}/{m}_")]
        script = runpy.run_path(str(root / "experiments/compare_from_logs.py"))
        assert script["main"](argv) == 0
        for table in ("summary.md", "orderings.md"):
            assert (out / table).read_text() == (logs.parent / table).read_text(), (name, table)
