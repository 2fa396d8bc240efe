"""The command line's shared pieces: argument types, the user-error exception, progress lines.

Every ``softpond`` subcommand (``cli`` for ``render``, the tools' ``register`` functions for the
others) parses sizes and times and reports progress the same way; they take these from here, so
no tool imports the command line itself.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys


class CliError(Exception):
    """A user error: printed as one line, exit code 2."""


class UsageError(SystemExit):
    """argparse's usage error (exit 2, its usage and error line already on stderr), carrying
    the message: ``cli.main`` adds the JSON object a command promises for it (``usage_json``)."""

    def __init__(self, message: str):
        super().__init__(2)
        self.message = message


# A value that starts with '-' and is a number, or a list of numbers: -1e308, -inf, -1,0, -.5.
# argparse takes only -1 and -1.5 for values and calls anything else after an option an
# unknown option ("expected one argument"); no softpond option looks like one of these.
NEGATIVE_VALUE = re.compile(r"^-(\.?\d|inf|nan)", re.IGNORECASE)


class Parser(argparse.ArgumentParser):
    """softpond's argument parser (its subcommands' too: argparse makes them of the parent's class).

    - A value may start with '-' when it is a number (``--time -1e308``, ``--probe -1,0``,
      ``--time -inf``): the option's own type then checks it and names the option, as for any
      other value, instead of argparse's "expected one argument".
    - A usage error raises ``UsageError`` (a SystemExit with code 2, as argparse's), after the
      same usage and ``prog: error:`` lines argparse prints.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_VALUE  # argparse's own test, widened

    def error(self, message):
        self.print_usage(sys.stderr)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise UsageError(message)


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


def one_line(msg: str) -> str:
    """An error message as one terminal line: every control character (a newline, an ESC byte
    from a hostile key or path) written as its escape, nothing cut."""
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in msg)


def error_text(e: BaseException) -> str:
    """The one line ``softpond: error:`` prints for ``e``: an OSError as FILE: reason (the file it
    names, escaped), anything else its message (``one_line``)."""
    if isinstance(e, OSError) and not isinstance(e, ValueError) and e.filename is not None:
        return one_line(f"{os.fsdecode(e.filename)}: {e.strerror or type(e).__name__}")
    return one_line(str(e)) if str(e) else type(e).__name__


def progress(msg: str, quiet: bool) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


MAX_FRAMES = 100_000  # frames of one --frames (as the items of a sweep: tools.batch.MAX_ITEMS)


class FrameTimes(tuple):
    """The times of a ``--frames START:STOP:STEP`` (a tuple of floats), with the range as given:
    ``text``, ``start``, ``stop``, ``step`` (``as_given`` for a data set's ``dataset.json``)."""

    def __new__(cls, times, text: str, start: float, stop: float, step: float):
        self = super().__new__(cls, times)
        self.text, self.start, self.stop, self.step = text, start, stop, step
        return self

    def as_given(self) -> dict:
        return {"given": self.text, "start": self.start, "stop": self.stop, "step": self.step, "count": len(self)}


def parse_frames(text: str) -> FrameTimes:
    """``--frames START:STOP:STEP``: the times START + i * STEP (float64, in that order of
    operations) for i = 0, 1, ... while below STOP, as Python's ``range`` counts (STOP is not
    a frame); STEP > 0, all finite, at least 1 and at most ``MAX_FRAMES`` frames."""
    parts = text.split(":")
    try:
        start, stop, step = (float(v) for v in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--frames: expected START:STOP:STEP in seconds, e.g. 0:4:0.5, "
                                         f"got {text!r}") from None
    if not all(math.isfinite(v) for v in (start, stop, step)):
        raise argparse.ArgumentTypeError(f"--frames: START, STOP and STEP must be finite, got {text!r}")
    if not step > 0:
        raise argparse.ArgumentTypeError(f"--frames: STEP must be > 0, got {text!r}")
    if not stop > start:
        raise argparse.ArgumentTypeError(f"--frames: STOP must be > START (STOP is not a frame), got {text!r}")
    n = (stop - start) / step
    if not n <= MAX_FRAMES:
        raise argparse.ArgumentTypeError(f"--frames: at most {MAX_FRAMES} frames, got {text!r} (~{n:.3g} frames)")
    times = []
    while start + len(times) * step < stop and len(times) <= MAX_FRAMES:
        times.append(start + len(times) * step)
    if len(times) > MAX_FRAMES or any(a == b for a, b in zip(times, times[1:])):
        # a STEP so small next to START that START + i * STEP rounds to the same time
        raise argparse.ArgumentTypeError(f"--frames: STEP {step!r} is too small to advance the time from {start!r}")
    return FrameTimes(times, text, start, stop, step)


def add_allow_folder(p) -> None:
    """``--allow-folder DIR`` (repeatable): a folder, besides the scene file's own, that the files a
    scene names may lie in (``scene.files.confined``; docs/scenes.md, "Files a scene names")."""
    p.add_argument("--allow-folder", action="append", default=[], metavar="DIR", dest="allow_folder",
                   help="let the scene and the mesh files it names read files in DIR too (repeatable); "
                        "otherwise a path that leaves the naming file's folder (.., absolute, ~, a URI) "
                        "is refused (docs/scenes.md)")


def allow_folders(args) -> tuple:
    """The ``--allow-folder`` folders, resolved; CliError naming the flag for one that is not a folder."""
    from .scene import SceneError
    from .scene.files import allowed_folders

    try:
        return allowed_folders(getattr(args, "allow_folder", None) or ())
    except SceneError as e:
        raise CliError(f"--allow-folder: {str(e).partition(': ')[2]}") from None


def command_line(argv) -> str:
    """The ``softpond`` command as it was typed (its arguments ``argv``), for a data set's
    ``dataset.json``: one shell line."""
    import shlex

    return shlex.join(["softpond", *map(str, argv)])
