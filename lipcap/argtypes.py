"""Argument types shared by the verbs: whole numbers and positive numbers with a one-line usage error."""

from __future__ import annotations

import argparse
import math

__all__ = ["whole_number", "positive_number"]


def whole_number(least: int = 0, why: str = ""):
    """An argparse ``type`` accepting whole numbers of at least ``least`` (``why`` says the reason)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number") from None
        if v < least:
            raise argparse.ArgumentTypeError(f"{text!r}: must be at least {least}{f' ({why})' if why else ''}")
        return v

    parse.__name__ = f"whole number >= {least}"
    return parse


def positive_number(text: str) -> float:
    """An argparse ``type`` accepting finite numbers above zero."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a positive number")
    return v
