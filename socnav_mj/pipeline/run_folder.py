"""One run folder: the directory a pipeline command owns while it trains, and what keeps it safe.

Every long run on this shared machine may be killed, restarted by a script, or started twice by
mistake; the rules below are written (and tested) once and used by pretrain, distill, adapt and
collect:
- **One writer.** `acquire()` takes a non-blocking `fcntl.flock` on `<folder>/lock` and holds it
  until `release()`; a second command on the same folder is refused at once with the holder's pid
  (two writers would interleave log rows and overwrite each other's checkpoints). The kernel drops
  the lock when the process dies, so a SIGKILL never leaves the folder locked.
- **Never destroy data.** `prepare(resume)` refuses a fresh start into a folder that already holds
  run files, and refuses `--resume` when the checkpoint is missing (a resume that silently started
  afresh would rewrite the logs of the run it was meant to continue).
- **Validate, then write.** Nothing is created before `acquire()`; pipelines build their env, config
  and agent first, so a bad argument leaves `--out` untouched and the corrected rerun is a fresh start.
- **Atomic files.** Checkpoints and JSON go through `common.atomic_write` (temporary file, fsync,
  `os.replace`); a kill mid-write leaves a `.<name>.<random>.tmp` that the next lock holder removes.
- **Logs follow the checkpoint.** CSV logs record their byte offset in the checkpoint; a resume
  truncates them to it, so rows written after the last checkpoint are not duplicated.
- **Signals.** `StopSignals` turns SIGTERM/SIGINT into a flag the loop polls at a step or episode
  boundary; the loop then checkpoints and the command exits non-zero with `resume_hint(...)`.
"""

from __future__ import annotations

import csv
import errno
import fcntl
import json
import os
import shlex
import signal
import sys
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from socnav_mj.pipeline.common import (
    ConfigMismatchError,
    RunDirError,
    atomic_torch_save,
    atomic_write_json,
    csv_truncate,
    load_checkpoint,
)

LOCK_NAME = "lock"
TMP_GLOB = ".*.tmp"  # the names `common.atomic_write` gives its temporary files


class RunFolderLocked(RunDirError):
    """Another process holds the run folder's lock."""


def identity_diffs(stored: Mapping[str, Any], requested: Mapping[str, Any],
                   keys: Sequence[str]) -> list[str]:
    """`key: run has A, requested B` for every differing key (nested dicts name `key.sub`)."""
    norm = json.loads(json.dumps({"a": {k: stored.get(k) for k in keys},
                                  "b": {k: requested.get(k) for k in keys}}, default=str))
    a, b = norm["a"], norm["b"]
    diffs = []
    for key in keys:
        if isinstance(a[key], dict) and isinstance(b[key], dict):
            for sub in sorted(set(a[key]) | set(b[key])):
                if a[key].get(sub) != b[key].get(sub):
                    diffs.append(f"{key}.{sub}: run has {a[key].get(sub)!r}, "
                                 f"requested {b[key].get(sub)!r}")
        elif a[key] != b[key]:
            diffs.append(f"{key}: run has {a[key]!r}, requested {b[key]!r}")
    return diffs


def check_identity(stored: Mapping[str, Any], requested: Mapping[str, Any], keys: Sequence[str],
                   source: str) -> None:
    """Raise ConfigMismatchError naming every identity key that differs (a silent mix of two
    configurations would corrupt the learning curves)."""
    diffs = identity_diffs(stored, requested, keys)
    if diffs:
        raise ConfigMismatchError(f"cannot resume: {source} differs from the request: "
                                  + "; ".join(diffs))


def resume_hint(command: Sequence[str], flag: str | None = "--resume") -> str:
    """The one-line hint printed when a run stops early: the exact command, with `flag` appended
    (`flag=None` for a command that continues without one)."""
    cmd = list(command)
    if flag is not None and flag not in cmd:
        cmd.append(flag)
    return f"to continue this run: {shlex.join(cmd)}"


def stopped_exit(tool: str, result: Mapping[str, Any], where: str, command: Sequence[str],
                 as_json: bool, flag: str | None = "--resume") -> int | None:
    """A run that a signal stopped after checkpointing: say where it stopped and how to continue
    (stderr), print its result if `as_json`, and give the exit status 128 + signal, since an
    unfinished run is not a success for scripts. None when the run finished."""
    signum = result.get("stopped_by_signal")
    if not signum:
        return None
    print(f"socnav-mj {tool}: stopped by signal {signum}{where}. {resume_hint(command, flag)}",
          file=sys.stderr)
    if as_json:
        print(json.dumps(result))
    return 128 + int(signum)


class StopSignals:
    """While active, SIGTERM and SIGINT set `signum` instead of stopping the process.

    The loop polls `signum` where its state is consistent (after a step or an episode), writes a
    checkpoint and returns; killing it mid-update would lose everything since the last checkpoint.
    Only the main thread can install handlers; elsewhere this is a no-op (signals act as usual).
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        self.signum = signum

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    @property
    def stop(self) -> bool:
        return self.signum is not None


class CsvLog:
    """Append-only CSV log whose byte offset goes into the checkpoint (a resume truncates to it)."""

    def __init__(self, path: Path, columns: Sequence[str], offset: int | None,
                 extrasaction: str = "ignore") -> None:
        self.path, self.columns = path, list(columns)
        if offset is None:
            path.write_text(",".join(self.columns) + "\n")
        else:
            csv_truncate(path, offset)
        self.f = open(path, "a", newline="")  # noqa: SIM115 - closed by close()
        self.writer = csv.DictWriter(self.f, self.columns, extrasaction=extrasaction)

    def write(self, row: Mapping[str, Any]) -> None:
        self.writer.writerow(row)
        self.f.flush()  # monitorable while running; a kill loses nothing the resume needs

    def write_line(self, line: str) -> None:
        self.f.write(line)
        self.f.flush()

    def offset(self) -> int:
        self.f.flush()
        return self.f.tell()

    def close(self) -> None:
        self.f.close()


class RunFolder:
    """A run folder (`--out` of a pipeline command), locked for the whole run.

    `data_names` are the files and folders that make up the run's data (config, logs, tb/...): a
    fresh start is refused when any of them exists. `checkpoint` is the file a resume needs.
    Use as `with RunFolder(path, ...) as folder:` or call `acquire()` / `release()`.
    """

    def __init__(self, path: str | Path, *, checkpoint: str = "checkpoint.pt",
                 data_names: Sequence[str] = ("config.json",)) -> None:
        self.path = Path(path)
        self.checkpoint_path = self.path / checkpoint
        self.config_path = self.path / "config.json"
        self.data_names = tuple(dict.fromkeys((*data_names, checkpoint)))
        self._lock_fd: int | None = None

    # ---- lock

    @property
    def lock_path(self) -> Path:
        return self.path / LOCK_NAME

    @property
    def locked(self) -> bool:
        return self._lock_fd is not None

    def acquire(self, blocking: bool = False) -> RunFolder:
        """Create the folder, take its lock and remove orphaned temporary files.

        Non-blocking by default (a second writer is refused at once); `blocking` waits, for short
        critical sections such as writing a summary that several processes share.
        """
        if self._lock_fd is not None:
            return self
        if self.path.exists() and not self.path.is_dir():
            raise RunDirError(f"{self.path} exists and is not a folder; pick another --out")
        self.path.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except OSError as e:
            holder = _read_pid(fd)
            os.close(fd)
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            raise RunFolderLocked(
                f"{self.path} is in use: another process (pid {holder}) holds {self.lock_path}; "
                "wait for it to finish or pick another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        os.fsync(fd)
        self._lock_fd = fd
        self.clean_orphans()
        return self

    def release(self) -> None:
        """Drop the lock (the lock file stays: deleting it would race with a new holder)."""
        if self._lock_fd is None:
            return
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
        finally:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> RunFolder:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()

    def _require_lock(self) -> None:
        if self._lock_fd is None:
            raise RunDirError(f"{self.path}: write attempted without holding the run folder's lock")

    def clean_orphans(self) -> list[Path]:
        """Remove `.*.tmp` files that a kill during an atomic write left behind (lock holder only).

        Covers the folder and its subfolders, except those that are run folders of their own (they
        have a lock file; their holder cleans them).
        """
        self._require_lock()
        removed = []
        dirs = [self.path] + [p for p in self.path.iterdir()
                              if p.is_dir() and not (p / LOCK_NAME).exists()]
        for d in dirs:
            for tmp in d.glob(TMP_GLOB):
                if tmp.is_file():
                    tmp.unlink(missing_ok=True)
                    removed.append(tmp)
        return removed

    # ---- state

    def existing_data(self) -> list[str]:
        return [n for n in self.data_names if (self.path / n).exists()]

    @property
    def has_checkpoint(self) -> bool:
        return self.checkpoint_path.is_file()

    def prepare(self, resume: bool) -> bool:
        """Check that the requested start fits the folder; returns True when resuming.

        Refuses (RunDirError, nothing touched): a fresh start into a folder holding run data, and a
        resume without a checkpoint (there is nothing to continue, and starting afresh would rewrite
        the logs that are there).
        """
        found = self.existing_data()
        if not resume:
            if found:
                raise RunDirError(
                    f"{self.path} already holds a run ({', '.join(found)}); pass --resume "
                    "to continue it or pick a new --out"
                )
            return False
        if not self.has_checkpoint:
            held = f" (it holds {', '.join(found)}, left untouched)" if found else ""
            raise RunDirError(
                f"cannot --resume {self.path}: no checkpoint {self.checkpoint_path.name} to resume "
                f"from{held}; start without --resume into an empty --out"
            )
        return True

    # ---- files

    def read_config(self) -> dict[str, Any]:
        try:
            return json.loads(self.config_path.read_text())
        except FileNotFoundError:
            raise RunDirError(f"{self.path} has a checkpoint but no config.json; cannot verify it")\
                from None
        except json.JSONDecodeError as e:
            raise RunDirError(f"{self.config_path} is not valid JSON ({e})") from e

    def write_config(self, config: Mapping[str, Any]) -> None:
        self._require_lock()
        atomic_write_json(self.config_path, config)

    def save_checkpoint(self, state: Mapping[str, Any]) -> int:
        """Atomic `torch.save` of the checkpoint; returns its size in bytes."""
        self._require_lock()
        return atomic_torch_save(self.checkpoint_path, dict(state))

    def load_checkpoint(self, expected_format: str) -> dict[str, Any]:
        return load_checkpoint(self.checkpoint_path, expected_format)

    def open_csv(self, name: str, columns: Sequence[str], offset: int | None,
                 extrasaction: str = "ignore") -> CsvLog:
        """A CSV log in the folder: fresh (header) when `offset` is None, else truncated to it."""
        self._require_lock()
        return CsvLog(self.path / name, columns, offset, extrasaction)


def _read_pid(fd: int) -> str:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 64).decode(errors="replace").strip()
    except OSError:
        text = ""
    return text or "unknown"
