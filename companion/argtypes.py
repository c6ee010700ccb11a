"""Checked numbers for command-line flags: argparse rejects NaN, inf and out-of-range values
with exit 2 and the flag named (``argument --obstacle-rate-hz: must be in (0, 100], got nan``),
as the config files do for their keys."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = ["bounded_float"]


def bounded_float(lo: float, hi: float, *, above: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a finite float in ``[lo, hi]`` (``(lo, hi]`` when ``above``)."""
    interval = f"{'(' if above else '['}{lo:g}, {hi:g}]"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (math.isfinite(value) and (value > lo if above else value >= lo) and value <= hi):
            raise argparse.ArgumentTypeError(f"must be a finite number in {interval}, got {text}")
        return value

    parse.__name__ = "number"  # argparse names the type in some messages
    return parse
