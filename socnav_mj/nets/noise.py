"""Random draws from a generator that may live on another device than the tensors they feed.

The learners keep their `torch.Generator`s on the CPU whatever device they compute on
(socnav_mj.algos.runtime says why: device-independent streams and checkpoints). These helpers draw
on the generator's device and move the result: on the CPU they are the plain torch calls (the same
streams, bit for bit); on CUDA the draws are the CPU stream's, copied over once per call.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["rand", "randint", "randn", "randperm"]


def _where(generator: torch.Generator | None, device: torch.device | str | None) -> torch.device:
    if generator is not None:
        return generator.device
    return torch.device("cpu") if device is None else torch.device(device)


def _moved(out: Tensor, device: torch.device | str | None) -> Tensor:
    if device is None or out.device == torch.device(device):
        return out
    return out.to(device, non_blocking=True)


def randn(shape: tuple[int, ...] | torch.Size, generator: torch.Generator | None = None,
          device: torch.device | str | None = None, dtype: torch.dtype = torch.float32) -> Tensor:
    """N(0, 1) of `shape` on `device`, drawn from `generator` (on the generator's device)."""
    return _moved(torch.randn(shape, generator=generator, dtype=dtype,
                              device=_where(generator, device)), device)


def rand(shape: tuple[int, ...] | torch.Size, generator: torch.Generator | None = None,
         device: torch.device | str | None = None, dtype: torch.dtype = torch.float32) -> Tensor:
    """U[0, 1) of `shape` on `device`, drawn from `generator`."""
    return _moved(torch.rand(shape, generator=generator, dtype=dtype,
                             device=_where(generator, device)), device)


def randint(low: int, high: int, shape: tuple[int, ...], generator: torch.Generator | None = None,
            device: torch.device | str | None = None) -> Tensor:
    """Integers in [low, high) of `shape` on `device`, drawn from `generator`."""
    return _moved(torch.randint(low, high, shape, generator=generator,
                                device=_where(generator, device)), device)


def randperm(n: int, generator: torch.Generator | None = None,
             device: torch.device | str | None = None) -> Tensor:
    """A permutation of 0..n-1 on `device`, drawn from `generator`."""
    return _moved(torch.randperm(n, generator=generator, device=_where(generator, device)), device)
