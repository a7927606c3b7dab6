"""Preallocated numpy replay buffer for dict observations (robot, pedestrians, mask).

Stores (s, a, r, s', terminated) plus optional named extras (e.g. residual RL's base actions).
Only `terminated` is stored as "done": a time-limit truncation must be added with terminated=False
and the true final observation as s', so the critic bootstraps through it.

`state_dict()` returns plain numpy arrays (for `np.savez`), or torch tensors with
`state_dict(as_torch=True)` (for `torch.save` / `torch.load(weights_only=True)`, which refuses
numpy arrays); `load_state_dict` accepts either, so a killed run resumes exactly.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

OBS_KEYS = ("robot", "pedestrians", "mask")


@dataclass
class Batch:
    """A minibatch of torch tensors. Shapes: obs/next_obs dicts as in the obs contract,
    action (B, A), reward (B,), terminated (B,) float 0/1, extras[name] (B, ...)."""

    obs: dict[str, Tensor]
    action: Tensor
    reward: Tensor
    next_obs: dict[str, Tensor]
    terminated: Tensor
    extras: dict[str, Tensor] = field(default_factory=dict)

    def to(self, device: torch.device | str) -> Batch:
        """The batch on `device`: one copy per tensor (none on the CPU, where `.to` returns the
        tensors themselves), asynchronous from pinned memory."""
        def mv(d: dict[str, Tensor]) -> dict[str, Tensor]:
            return {k: v.to(device, non_blocking=True) for k, v in d.items()}

        return Batch(
            mv(self.obs),
            self.action.to(device, non_blocking=True),
            self.reward.to(device, non_blocking=True),
            mv(self.next_obs),
            self.terminated.to(device, non_blocking=True),
            mv(self.extras),
        )


def obs_to_torch(
    obs: Mapping[str, Any], device: torch.device | str = "cpu"
) -> tuple[dict[str, Tensor], bool]:
    """Numpy obs dict (single or batched) -> batched float32 tensors, and whether it was batched."""
    batched = np.ndim(obs["robot"]) == 2
    out = {}
    for k in OBS_KEYS:
        a = np.asarray(obs[k], dtype=np.float32)
        out[k] = torch.as_tensor(a if batched else a[None], device=device)
    return out, batched


class ReplayBuffer:
    """Circular FIFO buffer, uniform sampling with replacement (as SB3/CleanRL).

    Args:
        capacity: number of transitions kept.
        n_peds: pedestrian slots N (fixed per buffer; tasks with another N use another buffer).
        action_dim: width of the stored action.
        robot_dim, ped_dim: observation widths (5 and 4 in the obs contract).
        extra_dims: optional extra per-transition float arrays, name -> trailing shape.
    Memory: ~2*(robot_dim + N*ped_dim)*4 + 2*N bytes per transition (mask stored as bool);
    1e6 transitions at N=30 is ~1.1 GB (np.zeros is lazily committed by the OS).
    """

    def __init__(
        self,
        capacity: int,
        n_peds: int,
        action_dim: int = 2,
        robot_dim: int = 5,
        ped_dim: int = 4,
        extra_dims: Mapping[str, int | tuple[int, ...]] | None = None,
    ) -> None:
        self.capacity = int(capacity)
        self.n_peds, self.action_dim = n_peds, action_dim
        self.robot_dim, self.ped_dim = robot_dim, ped_dim
        self.ptr = 0
        self.size = 0
        self.arrays: dict[str, np.ndarray] = {}
        for prefix in ("obs", "next_obs"):
            self.arrays[f"{prefix}.robot"] = np.zeros((capacity, robot_dim), np.float32)
            self.arrays[f"{prefix}.pedestrians"] = np.zeros((capacity, n_peds, ped_dim), np.float32)
            self.arrays[f"{prefix}.mask"] = np.zeros((capacity, n_peds), np.bool_)
        self.arrays["action"] = np.zeros((capacity, action_dim), np.float32)
        self.arrays["reward"] = np.zeros((capacity,), np.float32)
        self.arrays["terminated"] = np.zeros((capacity,), np.bool_)
        self.extra_names = tuple(extra_dims or ())
        for name, shape in (extra_dims or {}).items():
            shape = (shape,) if isinstance(shape, int) else tuple(shape)
            self.arrays[f"extra.{name}"] = np.zeros((capacity, *shape), np.float32)

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: Mapping[str, Any],
        action: Any,
        reward: Any,
        next_obs: Mapping[str, Any],
        terminated: Any,
        **extras: Any,
    ) -> None:
        """Add one transition (obs["robot"] of shape (5,)) or n transitions (shape (n, 5))."""
        batched = np.ndim(obs["robot"]) == 2
        n = len(obs["robot"]) if batched else 1
        if set(extras) != set(self.extra_names):
            raise ValueError(f"extras {sorted(extras)} != declared {sorted(self.extra_names)}")
        keep = min(
            n, self.capacity
        )  # more than capacity at once: only the newest `capacity` survive
        idx = (self.ptr + np.arange(n - keep, n)) % self.capacity
        values: dict[str, Any] = {"action": action, "reward": reward, "terminated": terminated}
        for prefix, o in (("obs", obs), ("next_obs", next_obs)):
            for k in OBS_KEYS:
                values[f"{prefix}.{k}"] = o[k]
        values |= {f"extra.{k}": v for k, v in extras.items()}
        for key, v in values.items():
            arr = self.arrays[key]
            v = np.asarray(v)
            if key.endswith(".mask"):
                v = v > 0.5
            arr[idx] = v.reshape((n, *arr.shape[1:]))[n - keep :]
        self.ptr = int((self.ptr + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(
        self, batch_size: int, rng: np.random.Generator, device: torch.device | str = "cpu"
    ) -> Batch:
        """Uniform minibatch (with replacement) as float32 torch tensors."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = rng.integers(0, self.size, size=batch_size)

        def get(key: str) -> Tensor:
            return torch.as_tensor(
                self.arrays[key][idx].astype(np.float32, copy=False), device=device
            )

        return Batch(
            obs={k: get(f"obs.{k}") for k in OBS_KEYS},
            action=get("action"),
            reward=get("reward"),
            next_obs={k: get(f"next_obs.{k}") for k in OBS_KEYS},
            terminated=get("terminated"),
            extras={k: get(f"extra.{k}") for k in self.extra_names},
        )

    def state_dict(self, as_torch: bool = False) -> dict[str, Any]:
        """Filled part of every array plus ptr/size/capacity, as numpy (or torch) arrays."""
        out: dict[str, Any] = {k: v[: self.size] for k, v in self.arrays.items()}
        out |= {k: np.asarray(getattr(self, k), np.int64) for k in ("ptr", "size", "capacity")}
        if as_torch:
            return {k: torch.from_numpy(v) for k, v in out.items()}  # zero-copy views
        return out

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore from `state_dict()` output (numpy, torch tensors, or an `np.load` NpzFile)."""

        def scalar(key: str) -> int:
            return int(np.asarray(state[key]).reshape(()))

        capacity = scalar("capacity")
        if capacity != self.capacity:
            raise ValueError(f"capacity mismatch: saved {capacity}, buffer {self.capacity}")
        missing = set(self.arrays) - set(state)
        if missing:
            raise ValueError(f"replay state is missing {sorted(missing)}")
        size = scalar("size")
        for k, arr in self.arrays.items():
            v = np.asarray(state[k])
            if v.shape[1:] != arr.shape[1:] or len(v) != size:
                raise ValueError(
                    f"replay state {k!r} has shape {v.shape}, expected {(size, *arr.shape[1:])}"
                )
            arr[:size] = v  # slots >= size are never sampled and get overwritten first
        self.size, self.ptr = size, scalar("ptr")
