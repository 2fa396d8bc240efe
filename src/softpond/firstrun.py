"""What a run says while numba compiles softpond's kernels: one line, then a progress bar.

A first run without usable shipped kernels (a source install, ``SOFTPOND_KERNELS=native``,
another CPU) compiles every kernel it calls, a minute or more; a run on a warm cache compiles
nothing and says nothing. numba's ``numba:compile`` event fires only for a real compile, never
for a cache load, so the first such event is the moment to speak:

- one line on stderr: how many kernels are left to compile and about how long that takes, from
  the compile time of each kernel a default render calls (``data/compile_estimates.json``,
  written by ``python scripts/compile_times.py --write-estimates`` on the machine it names),
  scaled by this machine's load (compiling is one thread: beside busy processes it gets a share
  of a core);
- where stderr is a terminal, while a kernel compiles, a bar redrawn in place (``\\r``) every
  second, whose time left is rescaled by how fast the kernels compiled so far went against
  their estimates (so a slower or faster machine corrects it within a kernel or two); it is
  erased when the kernel is done, so that what the command prints between kernels (its own
  progress lines) starts on a line of its own;
- elsewhere (a log, a pipe), that one line alone; and a summary line at the end either way.

A kernel is counted when it is called from Python (its callees compile inside it). A listed
kernel that is loaded from the cache instead leaves the count: the kernels still to come are
those listed whose dispatcher has no compiled signature yet, so the total is an upper bound that
shrinks where part of the cache is warm. ``-q`` silences all of it (the command line does not
call ``announce``).
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from contextlib import contextmanager
from functools import lru_cache

ESTIMATES_FILE = "compile_estimates.json"
BAR_WIDTH = 24
TICK_S = 1.0  # the terminal bar's redraw while a kernel compiles
ERASE = "\r\x1b[K"  # the bar's line, emptied between kernels


@lru_cache(maxsize=1)
def estimates() -> dict[str, float]:
    """``module.qualname`` -> seconds to compile that kernel (its first call from Python) where the
    file was made; {} when the file is missing or unreadable (the count is then of kernels seen)."""
    from . import resources

    try:
        data = json.loads((resources.data_dir() / ESTIMATES_FILE).read_text(encoding="utf-8"))
        return {str(k): float(v) for k, v in data["kernels"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return {}


def load_factor() -> float:
    """How much longer a one-thread compile takes here now than on a quiet machine: 1 while a
    core is free, else (runnable processes, this one included) / cores."""
    try:
        busy = os.getloadavg()[0]
    except (OSError, AttributeError):  # no load average on this platform
        return 1.0
    return max(1.0, (busy + 1.0) / (os.cpu_count() or 1))


def _compiled(name: str) -> bool:
    """Whether the kernel ``module.qualname`` has a signature in this process already (compiled
    or loaded from the cache); False where its module is not imported yet."""
    module, _, attr = name.rpartition(".")
    dispatcher = getattr(sys.modules.get(module), attr, None)
    return bool(getattr(dispatcher, "signatures", None))


def _name(event) -> str:
    f = event.data["dispatcher"].py_func
    return f"{f.__module__}.{f.__qualname__}"


class Progress:
    """The listener's state: kernels compiled, their time against their estimates, the line and
    the bar (module docstring)."""

    def __init__(self, out, table: dict[str, float], tty: bool, factor: float = 1.0):
        self.out, self.table, self.tty, self.factor = out, table, tty, factor
        self.depth, self.n, self.total_s, self.estimated_s = 0, 0, 0.0, 0.0
        self.started = self.kernel_started = self.kernel = None
        self.all_s = 0.0
        self.done: set[str] = set()
        self.lock = threading.Lock()

    def _write(self, text: str) -> None:
        try:
            self.out.write(text)
            self.out.flush()
        except (OSError, ValueError):  # a closed or broken stream never stops a render
            pass

    def _left(self) -> list[str]:
        """The listed kernels still to come: not compiled by this run, not loaded yet."""
        return [k for k in self.table if k not in self.done and not _compiled(k)]

    def _rate(self) -> float:
        """Seconds here per estimated second: the load factor until a listed kernel has compiled."""
        return self.total_s / self.estimated_s if self.estimated_s > 0 else self.factor

    def remaining_s(self) -> float:
        return sum(self.table[k] for k in self._left()) * self._rate()

    def first_line(self, kernel: str) -> str:
        if not self.table:
            return "softpond: compiling softpond's kernels for this CPU (first run only; later runs load them from the cache)"
        left = self._left()
        count = len(left) + (kernel not in left)
        return (f"softpond: compiling {count} kernel{'s' if count != 1 else ''} for this CPU, about "
                f"{max(1, round(self.remaining_s()))} s (first run only; later runs load them from the cache)")

    def bar(self, now: float) -> str:
        left = self._left()
        whole = self.n + len(left) + (self.depth > 0 and self.kernel not in left)  # the one under way counts
        frac = self.n / whole if whole else 1.0
        filled = int(round(frac * BAR_WIDTH))
        remaining = self.remaining_s()
        if self.depth and self.kernel in self.table:  # the kernel under way: its share already spent
            remaining = max(0.0, remaining - (now - self.kernel_started))
        return (f"\rsoftpond: [{'#' * filled}{'.' * (BAR_WIDTH - filled)}] {self.n}/{whole} kernels, "
                f"{now - self.started:.0f} s, about {remaining:.0f} s left\x1b[K")

    def start(self, name: str) -> None:
        with self.lock:
            now = time.perf_counter()
            self.depth += 1
            if self.depth == 1:  # a kernel called from Python (not a callee it compiles)
                self.kernel, self.kernel_started = name, now
                if self.started is None:
                    self.started = now
                    self._write(self.first_line(name) + "\n")
                if self.tty:
                    self._write(self.bar(now))

    def end(self, name: str) -> None:
        with self.lock:
            self.depth -= 1
            if self.depth:
                return
            now = time.perf_counter()
            took = now - self.kernel_started
            self.n += 1
            self.done.add(name)
            if name in self.table:  # the rate compares only what has an estimate
                self.total_s += took
                self.estimated_s += self.table[name]
            self.all_s = now - self.started
            if self.tty:
                self._write(ERASE)

    def tick(self) -> None:
        with self.lock:
            if self.tty and self.depth:
                self._write(self.bar(time.perf_counter()))

    def summary(self) -> str | None:
        if not self.n:
            return None
        return (f"softpond: compiled {self.n} kernel{'s' if self.n != 1 else ''} in {self.all_s:.1f} s; "
                "later runs load them from the cache")

@contextmanager
def announce(out):
    """While the block runs, say on ``out`` (stderr) when kernels compile (module docstring);
    yields the ``Progress`` (its ``summary()`` after the block)."""
    from numba.core import event

    try:
        tty = out.isatty()
    except (AttributeError, ValueError, OSError):
        tty = False
    progress = Progress(out, estimates(), tty, load_factor())

    class Listener(event.Listener):
        def on_start(self, ev):
            progress.start(_name(ev))

        def on_end(self, ev):
            progress.end(_name(ev))

    stop = threading.Event()

    def ticker():
        while not stop.wait(TICK_S):
            progress.tick()

    thread = threading.Thread(target=ticker, name="softpond-compile-bar", daemon=True)
    if tty:
        thread.start()
    try:
        with event.install_listener("numba:compile", Listener()):
            yield progress
    finally:
        stop.set()
        if tty:
            thread.join()
