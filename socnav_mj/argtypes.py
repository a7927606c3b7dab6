"""argparse `type=` / `action=` helpers shared by every `socnav-mj` command.

A bad value (`--threads 0`, `--episodes -5`, `--seeds 0 0`) stops at parsing with argparse's usage
line and one error line naming the flag, the value and what is allowed (exit 2, no traceback),
before any file is read or any run folder created.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from typing import Any


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1 (counts: episodes, steps, threads, window sizes)."""
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def nonneg_int(text: str) -> int:
    """An integer >= 0 (seeds; intervals where 0 means off)."""
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (learning rates, minutes between checkpoints)."""
    value = _float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}")
    return value


def float_in(lo: float, hi: float, *, hi_open: bool = False) -> Callable[[str], float]:
    """A finite number in [lo, hi] ([lo, hi) with `hi_open`)."""

    def parse(text: str) -> float:
        value = _float(text)
        if not (lo <= value and (value < hi if hi_open else value <= hi)):
            raise argparse.ArgumentTypeError(
                f"must be in [{lo:g}, {hi:g}{')' if hi_open else ']'}, got {text!r}"
            )
        return value

    parse.__name__ = f"float_in_{lo:g}_{hi:g}"
    return parse


class Distinct(argparse.Action):
    """`nargs="+"` values that must not repeat (`--seeds 0 0` would run seed 0 twice)."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        items = (
            list(values)
            if isinstance(values, Sequence) and not isinstance(values, str)
            else [values]
        )
        dups = sorted({v for v in items if items.count(v) > 1})
        if dups:
            raise argparse.ArgumentError(
                self, f"values must be distinct, got {items} ({', '.join(map(str, dups))} repeated)"
            )
        setattr(namespace, self.dest, items)


__all__ = ["Distinct", "float_in", "nonneg_int", "positive_float", "positive_int"]
