"""Small MLP builder shared by the encoders and heads."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def mlp(
    in_dim: int,
    hidden: Sequence[int],
    activation: type[nn.Module] = nn.ReLU,
) -> nn.Sequential:
    """Linear -> activation for every width in `hidden` (activation also after the last one).

    The output layer is left to the caller so it can insert penultimate normalisation before it.
    A ReLU works in place on its Linear's output (the same numbers, one allocation fewer per layer:
    a Linear's backward does not read its output, ReLU's reads only the result).
    """
    layers: list[nn.Module] = []
    d = in_dim
    for width in hidden:
        layers += [nn.Linear(d, width), nn.ReLU(inplace=True) if activation is nn.ReLU else activation()]
        d = width
    return nn.Sequential(*layers)


_INPLACE_ACTS: dict[type[nn.Module], Callable[[Tensor], Tensor]] = {
    nn.ReLU: lambda x: F.relu(x, inplace=True),
    nn.SiLU: lambda x: F.silu(x, inplace=True),
    nn.Mish: lambda x: F.mish(x, inplace=True),
}


def run_sequential(seq: nn.Sequential, x: Tensor, owned: bool = False) -> Tensor:
    """`seq(x)`, and without autograd the same numbers through the functional ops: F.linear per
    Linear and activations in place on the Linear's fresh output (never on the caller's `x`), with no
    module-call overhead. At batch 1 that overhead is a quarter of a DDIM decode; at batch 256 nil.
    Other modules (penultimate norm, ...) are called as they are. `owned`: the caller's x may be
    overwritten too (a temporary it made for this call)."""
    if torch.is_grad_enabled():
        return seq(x)
    fresh = owned  # whether x may be overwritten
    for m in seq:
        if type(m) is nn.Linear:
            x, fresh = F.linear(x, m.weight, m.bias), True
        elif fresh and type(m) in _INPLACE_ACTS:
            x = _INPLACE_ACTS[type(m)](x)
        else:
            x, fresh = m(x), False
    return x
