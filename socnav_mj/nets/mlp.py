"""Small MLP builder shared by the encoders and heads."""

from __future__ import annotations

from collections.abc import Sequence

from torch import nn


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
