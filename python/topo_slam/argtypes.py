"""Argument types shared by the ``topo-slam`` subcommands: a bad value makes argparse exit
with code 2 and a message that says what was expected."""

from __future__ import annotations

import argparse
import math

__all__ = [
    "drift",
    "gate",
    "int_at_least",
    "new_place",
    "nonnegative_float",
    "positive_float",
    "probability",
    "real",
    "spread",
    "threshold",
]


def int_at_least(lo: int):
    """An integer ``>= lo``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if value < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {value}")
        return value

    parse.__name__ = "integer"
    return parse


def real(text: str) -> float:
    """A finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def nonnegative_float(text: str) -> float:
    """A finite number ``>= 0``."""
    value = real(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """A finite number ``> 0``."""
    value = real(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def positive_or_none(text: str) -> float | None:
    """A real ``> 0``, or ``none`` (the option off)."""
    if text.strip().lower() == "none":
        return None
    return positive_float(text)


def gate(text: str) -> float | None:
    """A gate on squared Mahalanobis distances ``>= 0``, or ``none`` to disable it."""
    if text.strip().lower() == "none":
        return None
    value = real(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 or 'none', got {text!r}")
    return value


def _unit(text: str, note: str = "") -> float:
    value = real(text)
    if not 0 <= value < 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1){note}, got {text!r}")
    return value


def threshold(text: str) -> float:
    """A posterior threshold in ``[0, 1)`` (0 disables)."""
    return _unit(text, " (0 disables)")


def probability(text: str) -> float:
    """A probability in ``[0, 1)`` (of a wrong turn: 1 would leave no intended departure)."""
    return _unit(text)


def spread(text: str) -> float:
    """A finite number ``> 1``: how many times wider than the noise outliers spread."""
    value = real(text)
    if value <= 1:
        raise argparse.ArgumentTypeError(f"must be > 1, got {text!r}")
    return value


def new_place(text: str) -> float | tuple[float, float]:
    """The arrival prior's chance of a new place: ``P`` in (0, 1), fixed, or ``A,B``, the
    pseudo-counts of a Beta prior from which it is learned online."""
    parts = text.split(",")
    if len(parts) == 1:
        value = real(text)
        if not 0 < value < 1:
            raise argparse.ArgumentTypeError(f"must be in (0, 1) or A,B, got {text!r}")
        return value
    if len(parts) == 2:
        a, b = (real(x) for x in parts)
        if a > 0 and b > 0:
            return (a, b)
    raise argparse.ArgumentTypeError(f"expected P in (0, 1) or A,B with A, B > 0, got {text!r}")


def drift(text: str) -> tuple[float, float] | None:
    """Odometry drift ``T,H`` (docs/model.md 8.10): the translation drift per square root
    metre, ``> 0`` (0.02 for 2 %), and the heading drift in rad per square root metre,
    ``>= 0``; or ``none`` (off, e.g. over a log's recommendation)."""
    if text.strip().lower() == "none":
        return None
    parts = text.split(",")
    if len(parts) == 2:
        t, h = (real(x) for x in parts)
        if t > 0 and h >= 0:
            return (t, h)
    raise argparse.ArgumentTypeError(
        f"expected T,H with translation T > 0 and heading H >= 0, got {text!r}"
    )
