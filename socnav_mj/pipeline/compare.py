"""`socnav-mj compare`: every adaptation method on every task and seed, then the paper's comparison.

    socnav-mj compare --methods dsrl residual policy_decorator dppo \\
        --tasks Circle15 Corridor5Area Corridor5KeepLeft Corridor5KeepRight --seeds 0 1 2 \\
        --episodes 5000 --out runs/compare [--window 100] [--robot mecanum] [--dynamics NAME] \\
        [--base PATH] [--preset [METHOD=]NAME] [--update-schedule step|episode] [--device DEV] \\
        [--set method.key=value ...] [--jobs J] [--analyse-only] \\
        [--backend local|ray [--address ADDR] [--ray-cpus-per-run N] [--ray-gpus-per-run G] \\
         [--max-retries R]]

Why it looks like this:
- One run is one `socnav-mj adapt --seeds s` process into `<out>/<method>/<task>/seed_<s>/` (its log in
  `seed_<s>.log` next to it). A separate process per run keeps a crash, an out-of-memory kill or a
  stuck run local: the others go on, the failure is reported and the command exits non-zero at the end.
  Seeds of one method x task share an adapt `--out`, which adapt allows (it locks each seed folder).
- Every name (methods, tasks, robot, dynamics, presets, `--set` keys) is checked before the first
  process starts, and the runs' adapt command is parsed by adapt's own parser, so a typo costs nothing
  and leaves `--out` untouched. `--robot`, `--dynamics`, `--base`, `--update-schedule`, `--device`
  and the presets go into every run's adapt command; what each run recorded (its config.json
  settings) is repeated in `summary.json`.
- A rerun continues the grid: a finished run is skipped, a run with a checkpoint gets `--resume`
  (adapt continues it exactly), a run with data but no checkpoint is reported and left as it is (a
  fresh start would be refused by adapt, and deleting it is the user's call), a missing one starts.
  "Finished": at least `--episodes` rows in episodes.csv and a checkpoint written after the last row.
  The choice between start and `--resume` is made from the folder when the process starts
  (`start_run`), by both backends.
- Backends. `local` (default): `--jobs` processes at a time on this machine. `ray`: every run is a
  Ray task (`ray.remote`, `pip install 'socnav_mj[ray]'`) on a local Ray (`--jobs` CPUs) or on the
  cluster at `--address`; each task reserves `--ray-cpus-per-run` CPUs and `--ray-gpus-per-run` GPUs
  (default 1 with `--device cuda...`), runs the same adapt process as the local backend on its node,
  and is retried up to `--max-retries` times when its worker dies or its run is killed by a signal
  (a preempted node, the out-of-memory killer): the retry resumes from the last checkpoint, or
  starts again when the killed attempt had written no checkpoint yet. The runs land in the same
  folders, so the analysis is the same. On a cluster, `--out` must be on a filesystem that every node
  mounts at the same path (checked: each task reads a marker the driver wrote there), relative paths
  (`--out`, `--base`) resolve against the driver's working directory, which must exist on every node
  at the same path, and socnav_mj (the same version, with its learning extra) must be installed in
  the Python environment of every node: the workers run `python -m socnav_mj.pipeline.adapt` with
  their own interpreter; no code or data is shipped through Ray's runtime_env.
- The comparison itself is socnav_mj.eval.protocol's (paired differences from the unsteered base, window
  means, mean +- std over seeds), on finished runs only: Fig. per_eval_sim, `summary.{md,json}` and
  `orderings.{md,json}`, a check of the orderings the paper reads off that figure (Sec. V-C 1). Each
  ordering is reported as held, did not hold, or not measurable (a method or the seed spread missing).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import errno
import fcntl
import io
import json
import logging
import math
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from socnav_mj.algos.hparams import parse_set
from socnav_mj.argtypes import Distinct, float_in, nonneg_int, positive_float, positive_int

#: the paper's comparison methods by their registry names (Sec. V-A)
DSRL, RESIDUAL, DECORATOR, DPPO = "dsrl", "residual", "policy_decorator", "dppo"
#: methods that the paper reports dipping below the base's success during training
DIPPING = (RESIDUAL, DPPO)
MAX_DROP = 0.05  # (a) and (b): 5 points of success rate
HELD, NOT_HELD, NOT_MEASURABLE = "held", "did not hold", "not measurable"


class CompareError(ValueError):
    """A bad request (name, override, empty folder): reported before anything runs."""


# ---------------------------------------------------------------------------------------------------------
# the grid
# ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Run:
    """One (method, task, seed) of the grid and where it lives."""

    method: str
    task: str
    seed: int
    out: Path  # the compare --out

    @property
    def task_dir(self) -> Path:
        return self.out / self.method / self.task

    @property
    def seed_dir(self) -> Path:
        return self.task_dir / f"seed_{self.seed}"

    @property
    def log_path(self) -> Path:
        return self.task_dir / f"seed_{self.seed}.log"

    @property
    def label(self) -> str:
        return f"{self.method}/{self.task}/seed_{self.seed}"


def episode_rows(seed_dir: Path) -> int:
    """Data rows of `seed_dir/episodes.csv` (0 when missing); cheap enough to poll while runs train."""
    try:
        with open(seed_dir / "episodes.csv", "rb") as f:
            return max(sum(1 for _ in f) - 1, 0)
    except FileNotFoundError:
        return 0


def recorded_episodes(seed_dir: Path) -> int | None:
    """The episode target a run recorded in its config.json (None when unreadable)."""
    try:
        return int(json.loads((seed_dir / "config.json").read_text())["settings"]["episodes"])
    except (OSError, KeyError, ValueError, TypeError):
        return None


def run_state(seed_dir: Path, episodes: int | None) -> str:
    """`finished`, `resume` (a checkpoint to continue), `orphan` (data, no checkpoint) or `missing`.

    Finished needs the checkpoint to be newer than the last logged row: rows written after the last
    checkpoint are truncated by a resume, so such a run is continued, not counted.
    """
    ckpt, log = seed_dir / "checkpoint.pt", seed_dir / "episodes.csv"
    target = episodes if episodes is not None else recorded_episodes(seed_dir)
    if ckpt.is_file():
        done = (target is not None and log.is_file() and episode_rows(seed_dir) >= target
                and ckpt.stat().st_mtime_ns >= log.stat().st_mtime_ns)
        return "finished" if done else "resume"
    if seed_dir.is_dir() and any((seed_dir / n).exists()
                                 for n in ("config.json", "episodes.csv", "base_episodes.csv")):
        return "orphan"
    return "missing"


def parse_method_sets(items: Sequence[str], methods: Sequence[str]) -> dict[str, dict[str, Any]]:
    """`method.key=value` strings -> {method: {key: value}}; the method must be one of `methods`."""
    out: dict[str, dict[str, Any]] = {m: {} for m in methods}
    for item in items:
        lhs, sep, _ = item.partition("=")
        method, dot, _key = lhs.partition(".")
        if not sep or not dot or not _key.strip():
            raise CompareError(f"--set {item!r}: expected METHOD.KEY=VALUE, e.g. dsrl.noise_bound=3.0")
        method = method.strip()
        if method not in out:
            raise CompareError(f"--set {item!r}: method {method!r} is not in --methods {list(methods)}")
        key, value = parse_set(item.split(".", 1)[1])
        out[method][key] = value
    return out


def parse_presets(items: Sequence[str], methods: Sequence[str]) -> dict[str, str]:
    """`--preset NAME` (every method) and `--preset METHOD=NAME` (one) -> {method: preset name}.

    Presets are tables of each method's own baselines/<method>.toml, so a grid of several methods
    usually names the method; a method given two different presets is refused.
    """
    out: dict[str, str] = {}
    for item in items:
        method, sep, name = (s.strip() for s in item.rpartition("="))
        if not name or (sep and not method):
            raise CompareError(f"--preset {item!r}: expected NAME or METHOD=NAME, e.g. dsrl=paper_box")
        for m in [method] if sep else list(methods):
            if m not in methods:
                raise CompareError(f"--preset {item!r}: method {m!r} is not in --methods "
                                   f"{list(methods)}")
            if out.get(m, name) != name:
                raise CompareError(f"--preset gives {m} two presets ({out[m]!r} and {name!r})")
            out[m] = name
    return out


@dataclass
class Grid:
    """The validated request: what to run and how each run's adapt command looks."""

    methods: list[str]
    tasks: list[str]
    seeds: list[int]
    out: Path
    episodes: int | None
    window: int = 100
    robot: str = "mecanum"
    base: str | None = None
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    raw_sets: dict[str, list[str]] = field(default_factory=dict)  # method -> its `key=value` strings
    dynamics: str | None = None
    update_schedule: str | None = None
    presets: dict[str, str] = field(default_factory=dict)  # method -> preset name
    device: str | None = None  # forwarded to adapt only when given
    cwd: Path | None = None  # where the runs' relative paths resolve (None: this process's cwd)

    def runs(self) -> list[Run]:
        # seeds outermost: a grid cut short still has every method x task at the same seeds
        return [Run(m, t, s, self.out) for s in self.seeds for t in self.tasks for m in self.methods]

    def command(self, run: Run, resume: bool) -> list[str]:
        """The `socnav-mj adapt` process of one run (one seed, this grid's settings), with the
        interpreter of the process that calls it (on a Ray worker: that node's)."""
        assert self.episodes is not None
        cmd = [sys.executable, "-m", "socnav_mj.pipeline.adapt", "--task", run.task,
               "--method", run.method, "--robot", self.robot, "--episodes", str(self.episodes),
               "--seeds", str(run.seed), "--out", str(run.task_dir), "--window", str(self.window),
               "--traj-window", str(min(self.window, self.episodes)), "--no-progress", "--json"]
        for flag, value in (("--base", self.base), ("--dynamics", self.dynamics),
                            ("--update-schedule", self.update_schedule),
                            ("--preset", self.presets.get(run.method)), ("--device", self.device)):
            cmd += [flag, value] if value is not None else []
        cmd += [x for kv in self.raw_sets.get(run.method, []) for x in ("--set", kv)]
        return cmd + ["--resume"] * resume


def validate(methods: Sequence[str], tasks: Sequence[str], robot: str, base: str | None,
             sets: Sequence[str], check_configs: bool = True, *,
             presets: Mapping[str, str] | None = None, dynamics: str | None = None,
             update_schedule: str | None = None) -> dict[str, dict[str, Any]]:
    """Check every name before anything runs; returns the per-method overrides.

    Methods: the registry's adaptation methods; tasks: the task folders' names (exact spelling: they
    name the run folders); robot and dynamics: by building each task's env once; presets,
    `--update-schedule` and `--set`: through each method's own config check (what adapt does first),
    so a bad key fails here, not in worker 7 of 12.
    """
    from socnav_mj.algos.registry import method_names
    from socnav_mj.suite.config import task_files

    known_m = method_names("adaptation")
    bad_m = [m for m in methods if m not in known_m]
    if bad_m:
        raise CompareError(f"unknown method(s) {bad_m}; registered adaptation methods: {known_m}")
    from socnav_mj.tasknames import canonical_task

    known_t = sorted(task_files())

    def known(task: str) -> bool:
        try:
            return canonical_task(task) == task  # the recorded (versioned) name names the folder
        except ValueError:
            return False

    bad_t = [t for t in tasks if not known(t)]
    if bad_t:
        raise CompareError(f"unknown task(s) {bad_t}; known tasks: {known_t}")
    overrides = parse_method_sets(sets, methods)
    if not check_configs:
        return overrides
    from socnav_mj.pipeline.adapt import AdaptSettings, _make_env

    presets = presets or {}
    for m in methods:
        try:
            AdaptSettings(task=tasks[0], method=m, robot=robot, update_schedule=update_schedule,
                          overrides=overrides[m], preset=presets.get(m)).method_config()
        except ValueError as e:
            raise CompareError(f"method {m}: {e}") from e
    for t in tasks:
        _make_env(AdaptSettings(task=t, robot=robot, dynamics=dynamics)).close()
    if base is not None and not Path(base).is_file():
        raise CompareError(f"--base {base} does not exist")
    return overrides


def check_command(grid: Grid) -> None:
    """Parse the first run's adapt command with adapt's own parser, so that a flag or value adapt
    refuses (an unknown `--device`, say) fails once, here, instead of in every run."""
    from socnav_mj.pipeline import adapt as adapt_mod

    parser = argparse.ArgumentParser(prog="socnav-mj", exit_on_error=False)
    adapt_mod.register(parser.add_subparsers(dest="command"))
    argv = ["adapt", *grid.command(grid.runs()[0], resume=False)[3:]]
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            parser.parse_args(argv)
    except (SystemExit, argparse.ArgumentError) as e:
        lines = err.getvalue().strip().splitlines()
        raise CompareError(f"adapt refuses the runs' command: {lines[-1] if lines else e}") from None


# ---------------------------------------------------------------------------------------------------------
# running: one run, the same for both backends
# ---------------------------------------------------------------------------------------------------------
LOCK_WAIT_S = 600.0  # a retry waits this long for a killed attempt's adapt to checkpoint and exit
STOP_WAIT_S = 120.0  # an interrupted run gets this long to finish its episode and checkpoint
#: exits that mean "killed from outside" (preemption, out-of-memory killer, a lost worker), not a
#: bug of the run: adapt exits 128 + signal after checkpointing on SIGTERM/SIGINT
KILL_SIGNALS = frozenset({signal.SIGKILL, signal.SIGTERM, signal.SIGINT, signal.SIGHUP})
ORPHAN_WHY = ("holds data but no checkpoint.pt (killed before its first checkpoint); left untouched: "
              "delete the folder to start this run again")


class OrphanRun(CompareError):
    """A run folder with data but no checkpoint: neither a start nor a resume is possible."""


@dataclass
class Started:
    """A run's adapt process and its open log."""

    run: Run
    proc: subprocess.Popen
    log: IO[str]
    resume: bool
    t0: float = field(default_factory=time.monotonic)


def was_killed(rc: int | None) -> bool:
    """Did a process end by one of KILL_SIGNALS (rc -N from Popen, or 128 + N from a shell/adapt)?"""
    return rc is not None and rc != 0 and (-rc in KILL_SIGNALS or rc - 128 in KILL_SIGNALS)


def attempts(run: Run, token: str) -> int:
    """How many attempts of grid `token` started `run` (the `# pid` lines of its log)."""
    try:
        return run.log_path.read_text(errors="replace").count(f", attempt of grid {token}\n")
    except OSError:
        return 0


def discard_orphan(seed_dir: Path) -> list[str]:
    """Remove the run data of `seed_dir` under its lock (refused at once while a process holds it)."""
    from socnav_mj.pipeline.adapt import SEED_DATA
    from socnav_mj.pipeline.run_folder import RunFolder

    with RunFolder(seed_dir, data_names=SEED_DATA) as folder:
        names = folder.existing_data()
        for name in names:
            path = seed_dir / name
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    return names


def start_run(grid: Grid, run: Run, *, attempt_of: str | None = None,
              restart_own_orphan: bool = False, prefix: Sequence[str] = ()) -> Started | None:
    """Start `run`'s adapt process; None when the run is already finished.

    Start or `--resume` is decided now, from the folder (`run_state`), so a retry after a kill
    resumes from the checkpoint the killed attempt left. A folder with data but no checkpoint raises
    OrphanRun, unless `restart_own_orphan` and an earlier attempt of grid `attempt_of` started this
    run (its `# pid` line is in the log): then that attempt's data are deleted and the run starts again.
    `prefix` goes before the command (the Ray backend's die-with-parent wrapper).
    """
    state = run_state(run.seed_dir, grid.episodes)
    if state == "finished":
        return None
    if state == "orphan":
        if not (restart_own_orphan and attempt_of is not None and attempts(run, attempt_of) > 0):
            raise OrphanRun(ORPHAN_WHY)
        discard_orphan(run.seed_dir)
        state = "missing"
    resume = state == "resume"
    cmd = grid.command(run, resume)
    run.task_dir.mkdir(parents=True, exist_ok=True)
    log = open(run.log_path, "a")  # noqa: SIM115 - closed by stop_run when the process has ended
    try:
        log.write(f"$ {shlex.join(cmd)}\n")
        log.flush()
        proc = subprocess.Popen([*prefix, *cmd], stdout=log, stderr=subprocess.STDOUT, cwd=grid.cwd,
                                env=dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1"))
        log.write(f"# pid {proc.pid} on {socket.gethostname()} at {time.strftime('%Y-%m-%d %H:%M:%S')}"
                  + (f", attempt of grid {attempt_of}" if attempt_of else "") + "\n")
        log.flush()
    except BaseException:
        log.close()
        raise
    return Started(run, proc, log, resume)


def stop_run(started: Started, timeout_s: float = STOP_WAIT_S) -> None:
    """End a run's process: SIGTERM (adapt finishes the episode and checkpoints), SIGKILL after
    `timeout_s`; then close its log. A process that has exited is only reaped."""
    proc = started.proc
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout_s)
    started.log.close()


def end_entry(grid: Grid, started: Started) -> tuple[str, dict[str, Any]]:
    """("finished" | "failed", report entry) of an exited run: finished needs exit 0 and a finished
    folder (an adapt that stopped on a signal exits non-zero)."""
    run, rc = started.run, started.proc.returncode
    entry = {"run": run.label, "rc": rc, "wall_s": round(time.monotonic() - started.t0, 1),
             "resumed": started.resume}
    if rc == 0 and run_state(run.seed_dir, grid.episodes) == "finished":
        return "finished", entry
    return "failed", entry | {"log": str(run.log_path), "tail": _tail(run.log_path)}


def plan(grid: Grid) -> tuple[dict[str, list[dict[str, Any]]], list[tuple[Run, str]]]:
    """The report so far (finished runs skipped, orphans listed) and the runs to do with their state
    (`resume` or `missing`)."""
    assert grid.episodes is not None
    report: dict[str, list[dict[str, Any]]] = {"skipped": [], "orphans": [], "finished": [],
                                               "failed": []}
    todo: list[tuple[Run, str]] = []
    for run in grid.runs():
        state = run_state(run.seed_dir, grid.episodes)
        if state == "finished":
            report["skipped"].append({"run": run.label})
        elif state == "orphan":
            report["orphans"].append({"run": run.label, "path": str(run.seed_dir), "why": ORPHAN_WHY})
        else:
            todo.append((run, state))
    return report, todo


def _tail(path: Path, n: int = 5) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


class _Bar:
    """The grid's progress bar: runs done of the runs to do, episodes logged of the episodes due."""

    def __init__(self, runs: Sequence[Run], episodes: int, enabled: bool) -> None:
        self.runs, self.episodes = list(runs), episodes
        self.pbar = _progress(len(self.runs), episodes * len(self.runs), enabled and bool(self.runs))
        self.shown = self._rows()
        self.last: tuple[Any, ...] | None = None
        if self.pbar is not None:
            self.pbar.update(self.shown)

    def _rows(self) -> int:
        return sum(min(episode_rows(r.seed_dir), self.episodes) for r in self.runs)

    def update(self, done: int, **postfix: int) -> None:
        if self.pbar is None:
            return
        now = self._rows()  # a resume truncates rows logged after its checkpoint: never go back
        self.pbar.update(max(now - self.shown, 0))
        self.shown = max(now, self.shown)
        status = (done, *postfix.items())
        if status != self.last:  # redraw on news only (runs are minutes long)
            self.pbar.set_description(f"compare {done}/{len(self.runs)} runs", refresh=False)
            self.pbar.set_postfix(**postfix)
            self.last = status

    def close(self) -> None:
        if self.pbar is not None:
            self.pbar.close()


def _progress(total_runs: int, total_episodes: int, enabled: bool) -> Any:
    if not enabled:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total_episodes, unit="ep", desc=f"compare 0/{total_runs} runs", file=sys.stderr,
                dynamic_ncols=True)


@dataclass(frozen=True)
class RayOptions:
    """How the Ray backend connects and what each run's task reserves."""

    address: str | None = None  # None: start a local Ray
    num_cpus: float | None = None  # the local Ray's CPUs (--jobs x cpus_per_run)
    cpus_per_run: float = 1.0
    gpus_per_run: float = 0.0
    max_retries: int = 3


def run_grid(grid: Grid, jobs: int = 1, progress: bool = True, poll_s: float = 0.5,
             backend: str = "local", ray: RayOptions | None = None) -> dict[str, list[dict[str, Any]]]:
    """Run every missing or unfinished run of `grid`: `local`, at most `jobs` processes at a time;
    `ray`, one Ray task per run (`RayOptions`).

    Returns {"skipped", "orphans", "finished", "failed"}: lists of {"run", ...}. A failed run does not
    stop the others.
    """
    if backend not in BACKENDS:
        raise CompareError(f"unknown backend {backend!r}; one of {list(BACKENDS)}")
    report, todo = plan(grid)
    if not todo:
        return report
    assert grid.episodes is not None
    bar = _Bar([r for r, _ in todo], grid.episodes, progress)
    try:
        if backend == "ray":
            _run_ray(grid, todo, report, ray or RayOptions(), bar, poll_s)
        else:
            _run_local(grid, [r for r, _ in todo], report, jobs, bar, poll_s)
    finally:
        bar.close()
    return report


def _run_local(grid: Grid, todo: list[Run], report: dict[str, list[dict[str, Any]]], jobs: int,
               bar: _Bar, poll_s: float) -> None:
    queue, done = list(todo), 0
    running: dict[Run, Started] = {}
    try:
        while queue or running:
            while queue and len(running) < jobs:
                run = queue.pop(0)
                try:
                    started = start_run(grid, run)
                except OrphanRun as e:  # became one since the plan (another process)
                    report["orphans"].append({"run": run.label, "path": str(run.seed_dir),
                                              "why": str(e)})
                    done += 1
                    continue
                if started is None:  # finished since the plan
                    report["skipped"].append({"run": run.label})
                    done += 1
                    continue
                running[run] = started
            time.sleep(poll_s)
            for run in [r for r, s in running.items() if s.proc.poll() is not None]:
                started = running.pop(run)
                stop_run(started)
                status, entry = end_entry(grid, started)
                report[status].append(entry)
                done += 1
            bar.update(done, running=len(running), failed=len(report["failed"]))
    finally:
        for started in running.values():  # interrupted: stop our workers (they checkpoint)
            started.proc.terminate()
        for started in running.values():
            stop_run(started)


# ---------------------------------------------------------------------------------------------------------
# running: the Ray backend
# ---------------------------------------------------------------------------------------------------------
BACKENDS = ("local", "ray")
RAY_EXTRA = "pip install 'socnav_mj[ray]'"
RAY_MARKER = ".compare_ray_{token}"  # written by the driver into --out; every task reads it back
#: runs the command after asking the kernel for SIGTERM when the parent (the Ray worker) dies, so a
#: lost worker never leaves an adapt holding its folder's lock (SIGTERM: it checkpoints first)
_DIE_WITH_PARENT = ("import ctypes, os, signal, sys\n"
                    "ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))\n"
                    "if os.getppid() != int(sys.argv[1]):\n"
                    "    os._exit(128 + int(signal.SIGTERM))\n"
                    "os.execv(sys.argv[2], sys.argv[2:])\n")


class RunKilled(RuntimeError):
    """A run's process was killed by a signal: the Ray task raises it so that Ray retries the task
    (`retry_exceptions`), and the retry resumes the run."""

    def __init__(self, message: str, rc: int) -> None:
        super().__init__(message, rc)
        self.rc = rc

    def __str__(self) -> str:
        return str(self.args[0])


def import_ray() -> Any:
    """`ray`, or a one-line CompareError naming the extra that installs it."""
    try:
        import ray
    except ImportError:
        raise CompareError(f"--backend ray needs Ray, which is not installed: {RAY_EXTRA}") from None
    return ray


def _die_with_parent() -> list[str]:
    return [sys.executable, "-S", "-c", _DIE_WITH_PARENT, str(os.getpid())] \
        if sys.platform.startswith("linux") else []


def _wait_unlocked(seed_dir: Path, timeout_s: float, poll_s: float = 1.0) -> None:
    """Wait until no process holds `seed_dir/lock` (a killed attempt's adapt may still be writing
    its checkpoint), at most `timeout_s`; after that adapt itself refuses, naming the holder."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            fd = os.open(seed_dir / "lock", os.O_RDWR)
        except FileNotFoundError:
            return
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(fd, fcntl.LOCK_UN)
            return
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
        finally:
            os.close(fd)
        if time.monotonic() >= deadline:
            return
        time.sleep(poll_s)


def ray_run(grid: Grid, run: Run, token: str, fresh: bool) -> dict[str, Any]:
    """The Ray task of one run, on whichever node Ray picked: the local backend's `start_run`, waited
    for; {"status": report key, "entry": ...}. Raises RunKilled when the run was killed (Ray then
    retries), CompareError when this node does not share `--out` with the driver (not retried).
    `fresh`: the run was missing when the grid was planned, so data without a checkpoint found
    after an attempt of this grid are that attempt's and may be discarded."""
    marker = grid.out / RAY_MARKER.format(token=token)
    try:
        seen = marker.read_text().strip()
    except OSError:
        seen = None
    if seen != token:
        raise CompareError(f"node {socket.gethostname()} does not see {marker} that the driver "
                           "wrote: --out must be on a filesystem every node mounts at the same path")
    if grid.cwd is not None and not grid.cwd.is_dir():
        raise CompareError(f"node {socket.gethostname()} has no folder {grid.cwd}, the driver's "
                           "working directory: start compare from a folder every node mounts at the "
                           "same path")
    _wait_unlocked(run.seed_dir, LOCK_WAIT_S)
    prior = attempts(run, token)
    try:
        started = start_run(grid, run, attempt_of=token, restart_own_orphan=fresh,
                            prefix=_die_with_parent())
    except OrphanRun as e:
        return {"status": "orphans", "entry": {"run": run.label, "path": str(run.seed_dir),
                                               "why": str(e)}}
    if started is None:  # an earlier attempt finished it (its worker died before it returned)
        return {"status": "finished",
                "entry": {"run": run.label, "rc": 0, "wall_s": 0.0, "attempts": prior}}
    try:
        while started.proc.poll() is None:
            time.sleep(0.5)
    finally:  # also when Ray cancels the task (KeyboardInterrupt): the run checkpoints first
        stop_run(started)
    status, entry = end_entry(grid, started)
    entry |= {"node": socket.gethostname(), "attempts": prior + 1}
    rc = started.proc.returncode
    if status == "failed" and was_killed(rc):
        raise RunKilled(f"{run.label}: adapt was killed (exit {rc}) in attempt {prior + 1}; "
                        f"log {run.log_path}", rc)
    return {"status": status, "entry": entry}


def _check_ray_resources(ray: Any, opts: RayOptions) -> None:
    """Refuse a per-run request that no node can meet (Ray would queue the tasks forever)."""
    nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
    if any(r.get("CPU", 0.0) >= opts.cpus_per_run and r.get("GPU", 0.0) >= opts.gpus_per_run
           for r in nodes):
        return
    have = sorted({(r.get("CPU", 0.0), r.get("GPU", 0.0)) for r in nodes}, reverse=True)
    raise CompareError(
        f"no Ray node has {opts.cpus_per_run:g} CPU and {opts.gpus_per_run:g} GPU for one run "
        f"(nodes: {', '.join(f'{c:g} CPU / {g:g} GPU' for c, g in have) or 'none'}); lower "
        "--ray-cpus-per-run / --ray-gpus-per-run or start a node that has them")


def _ray_failure(run: Run, err: BaseException) -> dict[str, Any]:
    """The report entry of a task that ended in an exception (after its retries)."""
    cause = getattr(err, "cause", None) or err
    lines = str(cause).strip().splitlines() or [type(cause).__name__]
    return {"run": run.label, "rc": getattr(cause, "rc", None), "error": lines[-1],
            "log": str(run.log_path), "tail": _tail(run.log_path)}


def _run_ray(grid: Grid, todo: list[tuple[Run, str]], report: dict[str, list[dict[str, Any]]],
             opts: RayOptions, bar: _Bar, poll_s: float) -> None:
    # Ray prints its cluster's messages ("task failed, will be retried") to stdout, which is the
    # command's JSON under --json: they go to stderr with the progress bar
    with contextlib.redirect_stdout(sys.stderr):
        _run_ray_tasks(grid, todo, report, opts, bar, poll_s)


def _run_ray_tasks(grid: Grid, todo: list[tuple[Run, str]], report: dict[str, list[dict[str, Any]]],
                   opts: RayOptions, bar: _Bar, poll_s: float) -> None:
    ray = import_ray()
    own = not ray.is_initialized()  # a Ray this process already joined (tests, notebooks) stays up
    if own:  # "local": a new local Ray even where RAY_ADDRESS or a `ray start` would be found
        ray.init(address=opts.address or "local",
                 num_cpus=opts.num_cpus if opts.address is None else None,
                 include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False)
    # the tasks see absolute paths; `cwd` keeps a relative --base meaning what it means here (the
    # base is part of a run's identity, so it is passed as the user spelled it)
    remote_grid = dataclasses.replace(grid, out=grid.out.resolve(), cwd=Path.cwd())
    token = uuid.uuid4().hex[:12]
    marker = remote_grid.out / RAY_MARKER.format(token=token)
    pending: dict[Any, Run] = {}
    try:
        _check_ray_resources(ray, opts)
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(token + "\n")
        task = ray.remote(ray_run).options(
            num_cpus=opts.cpus_per_run, num_gpus=opts.gpus_per_run, max_retries=opts.max_retries,
            retry_exceptions=[RunKilled])
        for run, state in todo:
            remote_run = dataclasses.replace(run, out=remote_grid.out)
            pending[task.remote(remote_grid, remote_run, token, state == "missing")] = run
        done = 0
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=len(pending), timeout=poll_s)
            for ref in ready:
                run = pending.pop(ref)
                try:
                    result = ray.get(ref, timeout=60.0)
                    report[result["status"]].append(result["entry"])
                except Exception as e:  # RunKilled after the retries, a lost node, CompareError
                    report["failed"].append(_ray_failure(dataclasses.replace(
                        run, out=remote_grid.out), e))
                done += 1
            bar.update(done, pending=len(pending), failed=len(report["failed"]))
    finally:
        if pending:  # interrupted: cancel; a running task stops its run (SIGTERM: it checkpoints)
            for ref in pending:
                ray.cancel(ref)
            ray.wait(list(pending), num_returns=len(pending), timeout=STOP_WAIT_S)
        marker.unlink(missing_ok=True)
        if own:
            ray.shutdown()


# ---------------------------------------------------------------------------------------------------------
# analysis
# ---------------------------------------------------------------------------------------------------------
def finished_seeds(task_dir: Path, seeds: Sequence[int], episodes: int | None) -> list[int]:
    return [s for s in seeds if run_state(task_dir / f"seed_{s}", episodes) == "finished"]


def analyse_grid(out: Path, methods: Sequence[str], tasks: Sequence[str], seeds: Sequence[int],
                 window: int, episodes: int | None) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """analyse_run for every method x task over its finished seeds: ({method: {task: analysis}}, notes)."""
    from socnav_mj.eval.protocol import analyse_run

    analyses: dict[str, dict[str, Any]] = {m: {} for m in methods}
    notes: list[str] = []
    for m in methods:
        for t in tasks:
            task_dir = out / m / t
            done = finished_seeds(task_dir, seeds, episodes)
            missing = [s for s in seeds if s not in done]
            if missing:
                notes.append(f"{m}/{t}: seeds {missing} not finished, left out")
            if not done:
                continue
            try:
                r = analyse_run(task_dir, window=window, task=t, seeds=done)
            except ValueError as e:
                notes.append(f"{m}/{t}: {e}")
                continue
            if "diff" not in r:
                notes.append(f"{m}/{t}: no paired base episodes (run with --no-base-reference?)")
                continue
            r["base_checksums"] = sorted({_checksum(task_dir / f"seed_{s}") for s in done})
            r["settings"], differing = recorded_settings(task_dir, done)
            if differing:
                notes.append(f"{m}/{t}: the seeds recorded different settings ({', '.join(differing)}); "
                             f"seed {done[0]}'s are listed")
            analyses[m][t] = r
    return analyses, notes


#: config.json settings that only say how a run was kept (or where it is), not what it is
BOOKKEEPING_SETTINGS = ("task", "method", "episodes", "checkpoint_minutes", "checkpoint_every",
                        "traj_window")


def recorded_settings(task_dir: Path, seeds: Sequence[int]) -> tuple[dict[str, Any], list[str]]:
    """The settings the first of `seeds` recorded in its config.json (robot, dynamics, base, preset,
    update schedule, `--set` overrides, ...), and the keys in which another seed differs."""
    found = []
    for s in seeds:
        try:
            st = json.loads((task_dir / f"seed_{s}" / "config.json").read_text())["settings"]
        except (OSError, KeyError, ValueError, TypeError):
            continue
        found.append({k: v for k, v in st.items() if k not in BOOKKEEPING_SETTINGS})
    if not found:
        return {}, []
    first = found[0]
    differing = sorted({k for other in found[1:] for k in set(first) | set(other)
                        if first.get(k) != other.get(k)})
    return first, differing


def _checksum(seed_dir: Path) -> str:
    try:
        return str(json.loads((seed_dir / "config.json").read_text())["base_checksum"])[:16]
    except (OSError, KeyError, ValueError):
        return "unknown"


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def _episode_range(r: Mapping[str, Any], i: int) -> list[int]:
    end = int(r["episodes"][i])
    return [end - int(r["window"]), end - 1]


def worst_window(r: Mapping[str, Any], metric: str = "success_rate") -> dict[str, Any]:
    """Worst window Δ `metric` (lowest where larger is better, highest for nav time) of the seed mean,
    and of any single seed, with their episode ranges."""
    from socnav_mj.eval.protocol import METRICS

    sign = float(METRICS[metric]["better"])
    n = len(r["episodes"])
    mean = [sign * _num(v) for v in r["diff"][metric]["mean"][:n]]
    finite = [i for i in range(n) if math.isfinite(mean[i])]
    out: dict[str, Any] = {"mean": None, "mean_episodes": None, "seed": None, "seed_value": None,
                           "seed_episodes": None}
    if finite:
        i = min(finite, key=lambda k: mean[k])
        out |= {"mean": sign * mean[i], "mean_episodes": _episode_range(r, i)}
    best: tuple[float, int, int] | None = None
    for seed, d in zip(r["seeds"], r["per_seed_diff"], strict=True):
        for i, v in enumerate(d[metric][:n]):
            v = sign * _num(v)
            if math.isfinite(v) and (best is None or v < best[0]):
                best = (v, seed, i)
    if best is not None:
        out |= {"seed_value": sign * best[0], "seed": best[1],
                "seed_episodes": _episode_range(r, best[2])}
    return out


def summarise(r: Mapping[str, Any]) -> dict[str, Any]:
    """One method x task: final-window Δ (mean, std over seeds), worst window Δ success, spread."""
    n = len(r["episodes"])
    i = n - 1
    final = {m: {"mean": r["diff"][m]["mean"][i], "std": r["diff"][m]["std"][i]}
             for m in ("success_rate", "nav_time", "return")}
    stds = [_num(v) for v in r["diff"]["success_rate"]["std"][:n]]
    stds = [v for v in stds if math.isfinite(v)]
    return {
        "n_seeds": r["n_seeds"], "seeds": r["seeds"], "window": r["window"], "windows": n,
        "final_episodes": _episode_range(r, i), "final": final,
        "worst_success": worst_window(r, "success_rate"),
        "worst_nav_time": worst_window(r, "nav_time"),  # the paper's other sign of a dip
        "success_std_mean_over_windows": sum(stds) / len(stds) if stds else None,
        "base_checksums": r.get("base_checksums", []),
        "settings": r.get("settings", {}),  # what the runs recorded (robot, dynamics, preset, ...)
    }


def orderings(summary: Mapping[str, Mapping[str, Mapping[str, Any]]],
              tasks: Sequence[str]) -> dict[str, dict[str, Any]]:
    """The paper's orderings per task from `summary[method][task]` (see module doc); never assumed."""
    out: dict[str, dict[str, Any]] = {}
    for t in tasks:
        d = summary.get(DSRL, {}).get(t)
        res: dict[str, Any] = {}
        # (a) DSRL's worst window within 5 points of the base
        if d is None or d["worst_success"]["mean"] is None:
            res["a"] = {"verdict": NOT_MEASURABLE, "why": f"no finished {DSRL} run on {t}"}
        else:
            w = d["worst_success"]
            res["a"] = {"verdict": HELD if w["mean"] >= -MAX_DROP - 1e-12 else NOT_HELD,
                        "dsrl_worst": w["mean"], "episodes": w["mean_episodes"],
                        "worst_single_seed": w["seed_value"], "worst_seed": w["seed"],
                        "threshold": -MAX_DROP}
        # (b) residual RL and DPPO dip below DSRL's worst and below -5 points
        per: dict[str, Any] = {}
        for m in DIPPING:
            s = summary.get(m, {}).get(t)
            if d is None or d["worst_success"]["mean"] is None:
                per[m] = {"verdict": NOT_MEASURABLE, "why": f"no finished {DSRL} run on {t}"}
            elif s is None or s["worst_success"]["mean"] is None:
                per[m] = {"verdict": NOT_MEASURABLE, "why": f"no finished {m} run on {t}"}
            else:
                w, dw = s["worst_success"], d["worst_success"]["mean"]
                held = w["mean"] < dw and w["mean"] < -MAX_DROP
                per[m] = {"verdict": HELD if held else NOT_HELD, "worst": w["mean"],
                          "episodes": w["mean_episodes"], "dsrl_worst": dw,
                          "worst_single_seed": w["seed_value"], "worst_seed": w["seed"],
                          "worst_nav_time": s["worst_nav_time"]["mean"],  # context, not judged
                          "worst_nav_time_episodes": s["worst_nav_time"]["mean_episodes"]}
        res["b"] = {"verdict": _combine([p["verdict"] for p in per.values()]), "methods": per}
        # (c) Policy Decorator's spread over seeds larger than DSRL's
        p = summary.get(DECORATOR, {}).get(t)
        if d is None or p is None:
            res["c"] = {"verdict": NOT_MEASURABLE,
                        "why": f"no finished {DSRL if d is None else DECORATOR} run on {t}"}
        elif min(d["n_seeds"], p["n_seeds"]) < 2:
            res["c"] = {"verdict": NOT_MEASURABLE, "why": "a spread over seeds needs >= 2 seeds each"}
        else:
            fd, fp = d["final"]["success_rate"]["std"], p["final"]["success_rate"]["std"]
            md, mp = d["success_std_mean_over_windows"], p["success_std_mean_over_windows"]
            held = fp is not None and fd is not None and md is not None and mp is not None \
                and fp > fd and mp > md
            res["c"] = {"verdict": HELD if held else NOT_HELD,
                        "final_std": {DECORATOR: fp, DSRL: fd},
                        "mean_std_over_windows": {DECORATOR: mp, DSRL: md}}
        out[t] = res
    return out


def _combine(verdicts: Sequence[str]) -> str:
    """All held -> held; any measured failure -> did not hold; otherwise not measurable."""
    if NOT_HELD in verdicts:
        return NOT_HELD
    return HELD if verdicts and all(v == HELD for v in verdicts) else NOT_MEASURABLE


# ---------------------------------------------------------------------------------------------------------
# outputs
# ---------------------------------------------------------------------------------------------------------
def _pm(e: Mapping[str, Any], scale: float = 1.0, digits: int = 3) -> str:
    m, s = e.get("mean"), e.get("std")
    if m is None:
        return "–"
    return f"{scale * m:+.{digits}f}" + ("" if s is None else f" ± {scale * s:.{digits}f}")


def _pt(v: Any) -> str:
    return "–" if v is None else f"{100 * v:+.1f}"


def summary_markdown(summary: Mapping[str, Mapping[str, Any]], tasks: Sequence[str],
                     notes: Sequence[str]) -> str:
    lines = ["Differences from the paired unsteered base (adapted − base); mean ± std over seeds. "
             "Success in points (percentage points), nav time in s. Worst window: the lowest window "
             "Δ success of the seed mean, and of any single seed, with its episodes (numbered from 0).", "",
             "| task | method | seeds | final episodes | Δ success [pt] | Δ nav time [s] | Δ return | "
             "worst Δ success, seed mean [pt] (episodes) | worst Δ success, one seed [pt] (seed, episodes) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for t in tasks:
        for m, per_task in summary.items():
            s = per_task.get(t)
            if s is None:
                lines.append(f"| {t} | {m} | 0 | – | – | – | – | – | – |")
                continue
            f, w = s["final"], s["worst_success"]
            fe = s["final_episodes"]
            lines.append(
                f"| {t} | {m} | {s['n_seeds']} | {fe[0]}–{fe[1]} | {_pm(f['success_rate'], 100, 1)} | "
                f"{_pm(f['nav_time'], 1, 2)} | {_pm(f['return'])} | {_pt(w['mean'])} "
                f"({_rng(w['mean_episodes'])}) | {_pt(w['seed_value'])} (seed {w['seed']}, "
                f"{_rng(w['seed_episodes'])}) |")
    if notes:
        lines += ["", "Notes:", *[f"- {n}" for n in notes]]
    return "\n".join(lines) + "\n"


def _rng(r: Sequence[int] | None) -> str:
    return "–" if not r else f"{r[0]}–{r[1]}"


def orderings_markdown(result: Mapping[str, Mapping[str, Any]]) -> str:
    lines = ["Orderings of Fig. per_eval_sim (Sec. V-C 1), per task:",
             "(a) DSRL's worst window Δ success (seed mean) >= −5 points;",
             "(b) residual RL and DPPO dip below DSRL's worst window and below −5 points;",
             "(c) Policy Decorator's spread over seeds (std of final-window Δ success, and the mean "
             "std over windows) is larger than DSRL's.", "",
             "| task | (a) | (b) | (c) |", "|---|---|---|---|"]
    for t, r in result.items():
        a = r["a"]
        a_txt = a["verdict"] + (f": worst {_pt(a['dsrl_worst'])} pt ({_rng(a['episodes'])})"
                                if "dsrl_worst" in a else f" ({a['why']})")
        parts = []
        for m, p in r["b"]["methods"].items():
            if "worst" not in p:
                parts.append(f"{m} {p['verdict']} ({p['why']})")
                continue
            nav = p["worst_nav_time"]
            parts.append(f"{m} {p['verdict']}: worst {_pt(p['worst'])} pt ({_rng(p['episodes'])})"
                         + ("" if nav is None else f", worst Δ nav time {nav:+.2f} s "
                            f"({_rng(p['worst_nav_time_episodes'])})"))
        c = r["c"]
        if "final_std" in c:
            c_txt = (f"{c['verdict']}: final std {_pt(c['final_std'][DECORATOR]).lstrip('+')} vs "
                     f"{_pt(c['final_std'][DSRL]).lstrip('+')} pt, mean std "
                     f"{_pt(c['mean_std_over_windows'][DECORATOR]).lstrip('+')} vs "
                     f"{_pt(c['mean_std_over_windows'][DSRL]).lstrip('+')} pt")
        else:
            c_txt = f"{c['verdict']} ({c['why']})"
        lines.append(f"| {t} | {a_txt} | {r['b']['verdict']}: {'; '.join(parts)} | {c_txt} |")
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, methods: Sequence[str], tasks: Sequence[str], seeds: Sequence[int],
                  window: int, episodes: int | None) -> dict[str, Any]:
    """Analyse the finished runs under `out` and write the figure, summary and orderings."""
    analyses, notes = analyse_grid(out, methods, tasks, seeds, window, episodes)
    if not any(analyses[m] for m in methods):
        raise CompareError(f"no finished run under {out} for methods {list(methods)}, tasks "
                           f"{list(tasks)}, seeds {list(seeds)}" + (f" ({'; '.join(notes)})"
                                                                    if notes else ""))
    return write_comparison(out, analyses, notes, methods, tasks, seeds, window, episodes)


def write_comparison(out: Path, analyses: Mapping[str, Mapping[str, Any]], notes: list[str],
                     methods: Sequence[str], tasks: Sequence[str], seeds: Sequence[int],
                     window: int, episodes: int | None,
                     figure: str = "per_eval_sim") -> dict[str, Any]:
    """Fig. per_eval_sim, `summary.{json,md}` and `orderings.{json,md}` from analyses ({method:
    {task: analyse_run(...)}}), wherever those came from (a grid, or logs kept in results/).
    `figure` names the figure's files (the HITL experiment's is the paper's real_compare)."""
    from socnav_mj.eval.plots import plot_method_comparison
    from socnav_mj.pipeline.common import atomic_write_json

    summary = {m: {t: summarise(r) for t, r in analyses[m].items()} for m in methods}
    for t in tasks:
        sums = {c for m in methods for c in summary[m].get(t, {}).get("base_checksums", [])}
        if len(sums) > 1:
            notes.append(f"{t}: runs used different bases (checksums {sorted(sums)}); the paired "
                         "differences stay valid per run, the methods' curves start from different bases")
    order = orderings(summary, tasks)
    out.mkdir(parents=True, exist_ok=True)
    figs = plot_method_comparison(analyses, out / f"{figure}.png", tasks=tasks)
    meta = {"methods": list(methods), "tasks": list(tasks), "seeds": list(seeds), "window": window,
            "episodes": episodes, "notes": notes}
    atomic_write_json(out / "summary.json", meta | {"summary": summary, "analyses": analyses})
    (out / "summary.md").write_text(summary_markdown(summary, tasks, notes))
    atomic_write_json(out / "orderings.json", meta | {"orderings": order})
    (out / "orderings.md").write_text(orderings_markdown(order))
    return meta | {"figures": [str(p) for p in figs], "orderings": order}


# ---------------------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------------------
def canonical_tasks(tasks: Sequence[str]) -> list[str]:
    """Each task's one recorded name (`canonical_task`: any spelling, one run folder); an unknown
    name is kept as given, for `validate` to report with the others."""
    from socnav_mj.tasknames import canonical_task

    out = []
    for t in tasks:
        try:
            out.append(canonical_task(t))
        except ValueError:
            out.append(t)
    return out


def ray_options(args: argparse.Namespace) -> RayOptions | None:
    """The Ray backend's options from the flags; refuses Ray flags without `--backend ray` (they
    would be ignored) and `--jobs` with `--address` (a cluster's resources decide)."""
    ray_flags = {"--address": args.address, "--ray-cpus-per-run": args.ray_cpus_per_run,
                 "--ray-gpus-per-run": args.ray_gpus_per_run, "--max-retries": args.max_retries}
    if args.backend != "ray":
        given = [flag for flag, value in ray_flags.items() if value is not None]
        if given:
            raise CompareError(f"{', '.join(given)} only apply to --backend ray")
        return None
    if args.address is not None and args.jobs is not None:
        raise CompareError("--jobs sizes a local Ray; on the cluster at --address the resources per "
                           "run (--ray-cpus-per-run, --ray-gpus-per-run) decide how many run at once")
    cpus = 1.0 if args.ray_cpus_per_run is None else args.ray_cpus_per_run
    cuda = args.device is not None and args.device.startswith("cuda")
    gpus = (1.0 if cuda else 0.0) if args.ray_gpus_per_run is None else args.ray_gpus_per_run
    return RayOptions(address=args.address,
                      num_cpus=None if args.address is not None else (args.jobs or 1) * cpus,
                      cpus_per_run=cpus, gpus_per_run=gpus,
                      max_retries=3 if args.max_retries is None else args.max_retries)


def compare(args: argparse.Namespace) -> dict[str, Any]:
    out = Path(args.out)
    if args.backend == "ray" and not args.analyse_only:
        import_ray()  # at once: before seconds of validation
    ray = ray_options(args) if not args.analyse_only else None
    args.tasks = canonical_tasks(args.tasks)
    if len(set(args.tasks)) != len(args.tasks):
        raise CompareError(f"--tasks names one task twice (as {args.tasks})")
    presets = parse_presets(args.preset, args.methods)
    overrides = validate(args.methods, args.tasks, args.robot, args.base, args.set,
                         check_configs=not args.analyse_only, presets=presets,
                         dynamics=args.dynamics, update_schedule=args.update_schedule)
    report: dict[str, Any] = {}
    if not args.analyse_only:
        if args.episodes is None:
            raise CompareError("--episodes is required unless --analyse-only")
        raw: dict[str, list[str]] = {m: [] for m in args.methods}
        for item in args.set:
            lhs = item.partition("=")[0]
            raw[lhs.partition(".")[0].strip()].append(item.split(".", 1)[1])
        grid = Grid(list(args.methods), list(args.tasks), list(args.seeds), out, args.episodes,
                    window=args.window, robot=args.robot, base=args.base, overrides=overrides,
                    raw_sets=raw, dynamics=args.dynamics, update_schedule=args.update_schedule,
                    presets=presets, device=args.device)
        check_command(grid)
        report = run_grid(grid, jobs=args.jobs or 1, progress=not args.no_progress,
                          backend=args.backend, ray=ray)
    elif not out.is_dir():
        raise CompareError(f"--analyse-only: {out} does not exist (nothing to analyse)")
    try:
        result = write_outputs(out, args.methods, args.tasks, args.seeds, args.window, args.episodes)
    except CompareError as e:
        if args.analyse_only or not (report.get("failed") or report.get("orphans")):
            raise
        result = {"notes": [f"nothing analysed: {e}"], "orderings": {}}  # the failures say why
    return {"out": str(out)} | report | result


def cmd_compare(args: argparse.Namespace) -> int:
    result = compare(args)
    if args.json:
        print(json.dumps(result))
    else:
        for key in ("skipped", "finished"):
            if result.get(key):
                print(f"{key}: {', '.join(e['run'] for e in result[key])}")
        retried = [f"{e['run']} ({e['attempts']} attempts)" for e in result.get("finished", [])
                   if e.get("attempts", 1) > 1]
        if retried:
            print(f"retried: {', '.join(retried)}")
        for e in result.get("orphans", []):
            print(f"not resumed: {e['run']}: {e['why']}", file=sys.stderr)
        for e in result.get("failed", []):
            why = f" ({e['error']})" if e.get("error") else ""
            print(f"FAILED {e['run']} (exit {e['rc']}){why}, log {e['log']}:\n{e['tail']}",
                  file=sys.stderr)
        for n in result["notes"]:
            print(f"note: {n}")
        if result["orderings"]:
            print((Path(args.out) / "orderings.md").read_text())
            print(f"wrote {args.out}/per_eval_sim.png/.pdf, summary.md/.json, orderings.md/.json")
    bad = result.get("failed") or result.get("orphans")
    return 1 if bad else 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `compare` to the `socnav-mj` command line."""
    p = subparsers.add_parser("compare", help="run and compare adaptation methods (Fig. per_eval_sim)",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--methods", nargs="+", required=True, action=Distinct,
                   help="adaptation methods of the registry, e.g. dsrl residual policy_decorator dppo")
    p.add_argument("--tasks", nargs="+", required=True, action=Distinct,
                   help="e.g. Circle15 Corridor5Area Corridor5KeepLeft Corridor5KeepRight")
    p.add_argument("--seeds", type=nonneg_int, nargs="+", default=[0, 1, 2], action=Distinct)
    p.add_argument("--episodes", type=positive_int, default=None,
                   help="training episodes per run (required unless --analyse-only)")
    p.add_argument("--out", required=True, help="grid folder: <out>/<method>/<task>/seed_<s>/")
    p.add_argument("--window", type=positive_int, default=100, help="episodes per window (paper: 100)")
    p.add_argument("--robot", default="mecanum")
    p.add_argument("--dynamics", default=None, help="dynamics profile of every run, e.g. heavy_payload")
    p.add_argument("--base", default=None, help="base policy checkpoint (default: the shipped one)")
    p.add_argument("--preset", action="append", default=[], metavar="[METHOD=]NAME",
                   help="a [presets.NAME] table of baselines/<method>.toml, for one method "
                        "(dsrl=paper_box) or for every method of --methods (NAME)")
    p.add_argument("--update-schedule", default=None, metavar="step|episode",
                   help="adapt's --update-schedule for every run (default: each method's config; "
                        "DPPO has none: --set METHOD.update_schedule=... sets one method's)")
    p.add_argument("--device", default=None,
                   help="adapt's --device for every run (passed only when given); with "
                        "--backend ray, cuda... makes each run reserve a GPU")
    p.add_argument("--jobs", type=positive_int, default=None,
                   help="runs in parallel on this machine (default 1; with --backend ray: the "
                        "local Ray's runs at once)")
    p.add_argument("--backend", choices=BACKENDS, default="local",
                   help="local: processes on this machine; ray: one Ray task per run "
                        f"({RAY_EXTRA}); --out on a filesystem every node shares")
    p.add_argument("--address", default=None,
                   help="--backend ray: join this Ray cluster (e.g. auto, or HEAD:6379) instead of "
                        "starting a local one")
    p.add_argument("--ray-cpus-per-run", type=positive_float, default=None, metavar="N",
                   help="--backend ray: CPUs each run reserves (default 1; the run itself uses "
                        "one torch thread, as with the local backend)")
    p.add_argument("--ray-gpus-per-run", type=float_in(0.0, math.inf), default=None, metavar="G",
                   help="--backend ray: GPUs each run reserves, fractions allowed (default 1 with "
                        "--device cuda..., else 0)")
    p.add_argument("--max-retries", type=nonneg_int, default=None, metavar="R",
                   help="--backend ray: retries of a run whose worker died or whose process was "
                        "killed by a signal; the retry resumes it (default 3)")
    p.add_argument("--analyse-only", action="store_true", help="only analyse the finished runs")
    p.add_argument("--set", action="append", default=[], metavar="METHOD.KEY=VALUE",
                   help="a method's hyperparameter, e.g. --set dsrl.noise_bound=3.0")
    p.add_argument("--json", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_compare)
    return p
