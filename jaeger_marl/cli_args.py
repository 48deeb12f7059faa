"""argparse types shared by the command line and the benchmarks: bad values fail when the
arguments are parsed, not after minutes of work whose results would then be lost."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Callable, Optional


def output_file(example: str, suffixes: Optional[tuple[str, ...]] = None) -> Callable[[str], Path]:
    """The type of an option naming a file to write: not a folder (``example`` is the file name
    the message suggests in it), in a folder that exists or can be made and is writable, and, with
    ``suffixes``, one of those suffixes."""
    def parse(value: str) -> Path:
        path = Path(value)
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"{value} is a folder; give the file to write, "
                                             f"e.g. {path / example}")
        if suffixes and path.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(f"{value}: expected a {' or '.join(suffixes)} file")
        nearest = next(p for p in path.absolute().parents if p.exists())  # the root always exists
        if not nearest.is_dir():
            raise argparse.ArgumentTypeError(f"{value}: {nearest} is a file, not a folder")
        if not os.access(nearest, os.W_OK | os.X_OK):
            raise argparse.ArgumentTypeError(f"{value}: cannot write into {nearest}")
        return path
    return parse


def _whole_number(value: str, lowest: int) -> int:
    try:
        number = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {value!r}") from None
    if number < lowest:
        raise argparse.ArgumentTypeError(f"expected a number >= {lowest}, got {value}")
    return number


def positive_int(value: str) -> int:
    return _whole_number(value, 1)


def non_negative_int(value: str) -> int:
    return _whole_number(value, 0)


def _finite_number(value: str, above: float, inclusive: bool) -> float:
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {value!r}") from None
    if not ((number >= above if inclusive else number > above) and number < float("inf")):  # NaN fails
        raise argparse.ArgumentTypeError(f"expected a finite number {'>=' if inclusive else '>'} {above:g}, "
                                         f"got {value}")
    return number


def positive_float(value: str) -> float:
    return _finite_number(value, 0.0, inclusive=False)


def non_negative_float(value: str) -> float:
    return _finite_number(value, 0.0, inclusive=True)
