"""What every benchmark in bench/ shares: the one-line argument errors and the JSON-line output.

Not a benchmark itself (the leading underscore keeps it out of tests/test_bench.py's glob).
Every benchmark prints its figures as JSON objects, one per line, on stdout (progress and tables
go to stderr), so that tests and scripts read them with ``json.loads`` line by line.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, NoReturn


class Parser(argparse.ArgumentParser):
    """argparse with the project's one-line error style (``PROG: error: ...``, exit 2), as ``swarm``'s."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    """An argparse type: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not 0.0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def emit(figures: dict[str, Any]) -> None:
    """Print one JSON object on one line of stdout, flushed (a benchmark's figures)."""
    print(json.dumps(figures), flush=True)


def note(text: str) -> None:
    """Progress or a human-readable table: stderr, so that stdout stays JSON lines."""
    print(text, file=sys.stderr, flush=True)
