"""Where and how the learners run: the torch device, the CPU thread count, and the allocator.

Device. Every learner and the base policy run on one torch device, `--device cpu|cuda|cuda:N|auto`
(auto: the first CUDA device when torch sees one, else the CPU). The environment always runs on the
CPU; what crosses over is batched: a replay minibatch is sampled as CPU tensors and moved once per
gradient step (`Batch.to`), and acting moves one observation in and one action out. The agents'
random generators stay on the CPU whatever the device (socnav_mj.nets.noise draws there and moves
the draws), so a run's noise streams are those of a CPU run, its checkpoint holds a CPU generator state,
and a run may resume on another device. The device is recorded in a run's config.json but is not
part of what a resume must match: it changes where numbers are computed (CUDA kernels round
differently), not what is computed.

Threads. One torch thread is the default of every training command: the committed results were made
with it, and with two threads MKL splits the larger matrix products between threads, which rounds
them differently (tests/test_update_equivalence.py), so a run is reproducible bit for bit only at a
fixed thread count. On a 2-core machine two runs of one thread each also finish more work per hour
than one run of two threads (docs/performance.md has the measurements).

Allocator. glibc returns freed memory above its trim threshold to the OS and maps large blocks
afresh, so every gradient step of a learner with (B, N, E) intermediate tensors page-faults its
working set back in (measured: ~2,900 minor faults and ~10 ms of system time per DSRL update on
Circle15). `tune_allocator` keeps freed memory in the process instead; it changes no number.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

import torch

__all__ = ["DEVICE_CHOICES", "DeviceError", "check_device_spelling", "device_name", "resolve_device",
           "tune_allocator"]

#: what `--device` accepts (besides cuda:N)
DEVICE_CHOICES = ("cpu", "cuda", "auto")


class DeviceError(ValueError):
    """A device that does not exist here or is spelled wrong (a ValueError: the CLI prints it)."""


def check_device_spelling(spec: str) -> str:
    """`spec` normalised ("cpu", "cuda", "cuda:N" or "auto") if it is spelled as a device, whether or
    not that device exists here; DeviceError otherwise."""
    text = spec.strip().lower()
    if text in DEVICE_CHOICES:
        return text
    kind, _, index = text.partition(":")
    if kind == "cuda" and index.isdigit():
        return f"cuda:{int(index)}"
    raise DeviceError(f"unknown device {spec!r}; use cpu, cuda, cuda:N or auto")


def resolve_device(spec: str | torch.device | None = "cpu") -> torch.device:
    """The torch device of `spec`: "cpu", "cuda", "cuda:N", "auto" (CUDA if present) or a device.

    Raises DeviceError for anything else, and for a CUDA device this torch cannot use (a CPU build,
    no GPU, or an index past the last GPU), naming what is available.
    """
    if spec is None:
        spec = "cpu"
    if isinstance(spec, torch.device):
        spec = str(spec)
    if not isinstance(spec, str):
        raise DeviceError(f"device must be a string such as 'cpu', 'cuda' or 'auto', got {spec!r}")
    text = check_device_spelling(spec)
    if text == "auto":
        return torch.device("cuda", 0) if torch.cuda.is_available() else torch.device("cpu")
    if text == "cpu":
        return torch.device("cpu")
    dev = torch.device(text)
    if not torch.cuda.is_available():
        why = "this torch is a CPU build" if torch.version.cuda is None else "no CUDA GPU is visible"
        raise DeviceError(f"device {spec!r} asked for, but {why}; use --device cpu or auto")
    index = 0 if dev.index is None else dev.index
    count = torch.cuda.device_count()
    if index >= count:
        raise DeviceError(f"device {spec!r} asked for, but only {count} CUDA device(s) exist")
    return torch.device("cuda", index)


def device_name(device: torch.device) -> str:
    """A human description of `device` for records: 'cpu' or 'cuda:0 (<GPU name>)'."""
    if device.type == "cuda":
        return f"{device} ({torch.cuda.get_device_name(device)})"
    return str(device)


# glibc mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
_TUNED = {"trim_threshold": 512 << 20, "top_pad": 16 << 20, "mmap_threshold": 32 << 20}
_DEFAULT = {"trim_threshold": 128 << 10, "top_pad": 128 << 10, "mmap_threshold": 128 << 10}


def tune_allocator(enable: bool = True) -> bool:
    """Keep freed heap memory in the process (glibc only); returns whether the setting took.

    With `enable=False` glibc's documented defaults are restored (128 KiB each), which turns its
    dynamic mmap threshold off: use that only to measure the difference (benchmarks do).
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl or another libc without mallopt
        return False
    values = _TUNED if enable else _DEFAULT
    ok = [mallopt(_M_MMAP_THRESHOLD, values["mmap_threshold"]),
          mallopt(_M_TRIM_THRESHOLD, values["trim_threshold"]),
          mallopt(_M_TOP_PAD, values["top_pad"])]
    return all(r == 1 for r in ok)
