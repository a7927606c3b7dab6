"""What the adaptation tests compare between two runs: every checkpointed tensor, and the logs without
their wall-clock columns (shared by test_adapt, test_dppo and test_device)."""

from __future__ import annotations

import csv
from pathlib import Path

import torch

from socnav_mj.pipeline import adapt as adapt_mod
from socnav_mj.pipeline.common import load_checkpoint

#: the log columns that differ between two identical runs (timers)
TIMING = {"env_s", "act_s", "update_s", "wall_s"}


def checkpoint_leaves(run_dir: Path, parts: tuple[str, ...] = ("agent", "replay"),
                      tensors_only: bool = True) -> dict[str, object]:
    """The leaves of the final checkpoint's `parts`, flattened by path: its tensors, or with
    `tensors_only=False` every value (counts, RNG states, timers as well)."""
    state = load_checkpoint(run_dir / "checkpoint.pt", adapt_mod.CHECKPOINT_FORMAT)
    out: dict[str, object] = {}

    def walk(prefix: str, obj: object) -> None:
        if isinstance(obj, dict):
            for k, v in obj.items():
                walk(f"{prefix}/{k}", v)
        elif isinstance(obj, (list, tuple)):
            for i, v in enumerate(obj):
                walk(f"{prefix}/{i}", v)
        elif isinstance(obj, torch.Tensor) or not tensors_only:
            out[prefix] = obj

    walk("", {k: state[k] for k in parts})
    return out


def agent_tensors(run_dir: Path) -> dict[str, torch.Tensor]:
    """Every tensor of the final checkpoint's agent, optimiser and replay states, flattened by path."""
    return checkpoint_leaves(run_dir)  # type: ignore[return-value]


def rows(path: Path) -> list[dict[str, str]]:
    """A CSV log's rows without the timing columns."""
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]
