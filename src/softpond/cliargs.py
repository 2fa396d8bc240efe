"""The command line's shared pieces: argument types, the user-error exception, progress lines.

Every ``softpond`` subcommand (``cli`` for ``render``, the tools' ``register`` functions for the
others) parses sizes and times and reports progress the same way; they take these from here, so
no tool imports the command line itself.
"""

from __future__ import annotations

import argparse
import math
import sys


class CliError(Exception):
    """A user error: printed as one line, exit code 2."""


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size: expected WxH, e.g. 512x512, got {text!r}") from None
    if not (1 <= w <= 8192 and 1 <= h <= 8192):
        raise argparse.ArgumentTypeError(f"--size: width and height must be in 1..8192, got {text!r}")
    return w, h


def parse_time(text: str) -> float:
    try:
        t = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--time: expected seconds, got {text!r}") from None
    if not math.isfinite(t):
        raise argparse.ArgumentTypeError(f"--time: must be finite, got {text!r}")
    return t


def progress(msg: str, quiet: bool) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)
