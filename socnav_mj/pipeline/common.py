"""Run-directory helpers shared by the training pipelines (pretrain now; DSRL and the rest later).

Why a module of its own: every long run on this machine must survive being killed, so config
records, atomic writes, RNG capture and checkpoint loading are written (and tested) once.
- `config.json` records everything that defines a run, and a pipeline raises ConfigMismatchError
  when asked to resume a run directory with a different algorithm, task, seed or hyperparameters
  (a silent mix would corrupt the learning curves; see pretrain.check_same_run).
- Checkpoints are `torch.save` dicts written to a temporary file and `os.replace`d, so a kill
  during the write leaves the previous checkpoint intact; they load with `weights_only=True`
  (no pickled code), hence RNG states are stored as JSON strings and tensors.
"""

from __future__ import annotations

import json
import os
import platform
import random
import sys
import tempfile
from collections.abc import Callable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import torch


class PipelineError(ValueError):
    """Base class: a ValueError so the CLI prints it as a one-line error (exit code 2)."""


class CheckpointError(PipelineError):
    """A checkpoint that cannot be read (corrupt, truncated) or is not one of ours (foreign)."""


class ConfigMismatchError(PipelineError):
    """Resuming a run directory with settings that differ from the ones it was started with."""


class RunDirError(PipelineError):
    """The run directory is in a state that does not allow the requested action."""


def source_revision() -> str:
    """`<git commit>[+dirty]` of the socnav_mj checkout, or "unknown" (an installed wheel, no git).

    The package version stays 0.1.0 while the simulator changes under it; a resume that finds a
    different environment can then say which code the run was trained with.
    """
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()  # fmt: skip
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--", "socnav_mj",
                                "tasks", "assets", "baselines"], capture_output=True, text=True,
                               timeout=10, check=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def package_versions() -> dict[str, str]:
    """Versions of the packages that decide a run's numbers (recorded in config.json)."""
    out = {"python": sys.version.split()[0], "platform": platform.platform(),
           "socnav_mj_source": source_revision()}  # fmt: skip
    for name in ("socnav_mj", "torch", "numpy", "mujoco", "dm-control", "gymnasium", "navground"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: str | Path, write: Callable[[BinaryIO], Any]) -> int:
    """Run `write(file)` on a temporary file beside `path`, then `os.replace` it into place.

    A run killed mid-write leaves the previous file intact (never a half-written one). Returns
    the new file's size in bytes.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would make copied experts unreadable to others
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path.stat().st_size


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` atomically (see `atomic_write`)."""
    atomic_write(path, lambda f: f.write(data))


def atomic_write_json(path: str | Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def atomic_torch_save(path: str | Path, obj: Any) -> int:
    """`torch.save` atomically; returns the file size in bytes."""
    return atomic_write(path, lambda f: torch.save(obj, f))


def load_checkpoint(path: str | Path, expected_format: str) -> dict[str, Any]:
    """`torch.load(weights_only=True)` with errors that say what is wrong with the file.

    Raises CheckpointError for a missing, corrupt/truncated or foreign file (no `format` key, or
    another format than `expected_format`).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # zipfile/pickle/runtime errors all mean "unreadable"
        raise CheckpointError(
            f"checkpoint {path} is corrupt or unreadable ({type(e).__name__}: {str(e)[:200]})"
        ) from e
    if not isinstance(obj, dict) or "format" not in obj:
        raise CheckpointError(
            f"checkpoint {path} is a foreign file: not a socnav_mj checkpoint (no 'format' key)"
        )
    if obj["format"] != expected_format:
        raise CheckpointError(
            f"checkpoint {path} is a foreign file: format {obj['format']!r}, "
            f"expected {expected_format!r}"
        )
    return obj


def capture_rng(np_rng: np.random.Generator) -> dict[str, Any]:
    """States of the loop's numpy Generator, Python's `random` and torch's global RNG.

    JSON strings (not raw dicts with 128-bit ints / tuples) keep the checkpoint loadable with
    `weights_only=True`.
    """
    return {
        "numpy": json.dumps(np_rng.bit_generator.state),
        "python": json.dumps(random.getstate()),
        "torch": torch.get_rng_state(),
    }


def restore_rng(state: Mapping[str, Any], np_rng: np.random.Generator) -> None:
    """Inverse of `capture_rng` (the Generator is restored in place)."""
    np_rng.bit_generator.state = json.loads(state["numpy"])
    version, internal, gauss = json.loads(state["python"])
    random.setstate((version, tuple(internal), gauss))
    torch.set_rng_state(state["torch"])


def device_arg(text: str) -> str:
    """argparse type of every training command's `--device`: the spelling is checked here (cpu,
    cuda, cuda:N, auto); whether the device exists is checked where the run starts, so a command
    prepared on a machine without a GPU (a cluster driver) still parses."""
    import argparse

    from socnav_mj.algos.runtime import check_device_spelling

    try:
        return check_device_spelling(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def obs_to_tensors(obs: Mapping[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """A numpy obs dict as torch tensors (copies), for checkpoints."""
    return {k: torch.from_numpy(np.array(v)) for k, v in obs.items()}


def csv_truncate(path: Path, offset: int) -> None:
    """Cut a log file back to `offset` bytes (rows written after the last checkpoint are
    re-written by the resumed run, so they must not appear twice)."""
    size = path.stat().st_size if path.exists() else 0
    if size < offset:
        raise RunDirError(
            f"{path} has {size} bytes but the checkpoint expects at least {offset}: the log was "
            "truncated or replaced after the checkpoint was written"
        )
    with open(path, "r+b") as f:
        f.truncate(offset)
