"""How softpond compiles its kernels: the numba options every kernel shares, defined once.

Every ``@njit`` in softpond is this one, which fixes:

- ``cache=True``: compiled code is kept beside the source, so a process after the first loads
  it instead of compiling (docs/performance.md, "Cold compile");
- no ``fastmath``, ever: LLVM may then neither reorder nor contract ``a * b + c`` into a fused
  multiply-add, so every operation rounds where the source says and the bits are the same on
  every CPU;
- softpond's kernel cache in place of numba's (``kernelcache.KernelCache``): entries keyed to
  every source the kernel can see, checked against their index before they are read, a cache
  that cannot be read or written never failing a render, and the kernels a release wheel ships
  compiled for a baseline CPU;
- ``error_model="numpy"``: a division by zero gives the IEEE result (inf or NaN), as NumPy's
  division does, instead of numba's default Python model, which tests every divisor and raises
  ``ZeroDivisionError``. That test is a branch before every division, and a loop with a branch
  that may raise cannot be vectorized, so the default model kept every kernel scalar. No
  quotient changes: IEEE division is correctly rounded either way. (Integer ``//`` and ``%`` by
  zero give 0 under this model; softpond divides integers only by sizes it has checked.)

Pass numba's other options as usual (``parallel=True``, ``inline="always"``).

``announce_compiles`` makes a first run say that it compiles (the command line turns it on):
numba's ``numba:compile`` event fires only for a real compile, never for a cache load.
"""

from __future__ import annotations

import time
from contextlib import contextmanager

from numba import njit as _njit
from numba import prange
from numba.core import event as _event

from . import kernelcache

__all__ = ["njit", "prange", "OPTIONS", "readonly"]

OPTIONS = {"cache": True, "error_model": "numpy"}


def njit(func=None, **options):
    """``numba.njit`` with softpond's options (``OPTIONS``); usable as ``@njit`` or ``@njit(...)``."""
    if "fastmath" in options:
        raise ValueError("softpond kernels never use fastmath: it lets LLVM change the bits")
    opts = {**OPTIONS, **options}
    cache = opts.pop("cache")  # numba's own cache is replaced by softpond's (kernelcache)

    def make(f):
        d = _njit(**opts)(f)
        return kernelcache.install(d) if cache else d

    return make if func is None else make(func)


def readonly(a):
    """``a`` as a read-only view (no copy): numba specializes a kernel on each argument's
    writeable flag, so an input that arrives writeable from one scene (a mesh file's indices) and
    read-only from another (the default scene's frozen meshes) would compile the kernel twice.
    Inputs pass through this and every kernel compiles once."""
    if a.flags.writeable:
        a = a.view()
        a.flags.writeable = False
    return a


# -- saying that kernels compile (the command line turns it on) ----------------------------------

NOTICE = ("softpond: compiling softpond's kernels for this CPU, first run only: about a minute on 2 cores "
          "(the default scene; every kernel, `softpond warmup`, on all cores: about as long); numba's cache "
          "keeps them for later runs, and a release wheel ships them compiled (docs/performance.md, "
          "'The first run and the kernel cache')")
PROGRESS_EVERY_S = 5.0  # a progress line at most this often, and for every kernel that takes longer


class _Announcer:
    """A listener on numba's ``numba:compile`` events, which fire only when a kernel is really
    compiled (not loaded from the cache): the first says ``NOTICE`` once, then the kernels called
    from Python (not their callees, which compile inside them) are counted and timed."""

    def __init__(self, out):
        self.out, self.depth, self.n, self.total_s = out, 0, 0, 0.0
        self.started = self.last = None

    def _say(self, line: str) -> None:
        try:
            print(line, file=self.out, flush=True)
        except (OSError, ValueError):  # a closed or broken stream: the notice never stops a render
            pass

    def notify(self, event) -> None:
        now = time.perf_counter()
        if event.is_start:
            if self.depth == 0:
                if self.started is None:
                    self._say(NOTICE)
                    self.last = now
                self.started = now
            self.depth += 1
            return
        self.depth -= 1
        if self.depth:
            return
        took = now - self.started
        self.n += 1
        self.total_s += took
        if took >= PROGRESS_EVERY_S or now - self.last >= PROGRESS_EVERY_S:
            name = event.data["dispatcher"].py_func.__name__
            self._say(f"softpond:   compiled {name} in {took:.1f} s ({self.n} kernels, {self.total_s:.0f} s so far)")
            self.last = now

    def summary(self) -> str | None:
        if not self.n:
            return None
        return (f"softpond: compiled {self.n} kernel{'s' if self.n != 1 else ''} in {self.total_s:.1f} s; "
                "later runs load them from the cache")


@contextmanager
def announce_compiles(out):
    """While the block runs, say on ``out`` (stderr) when kernels compile: ``NOTICE`` once, then
    their progress; yields the ``_Announcer`` (its ``summary()`` after the block)."""
    announcer = _Announcer(out)
    with _event.install_listener("numba:compile", _Listener(announcer)):
        yield announcer


class _Listener(_event.Listener):
    def __init__(self, announcer):
        self.announcer = announcer

    def on_start(self, event):
        self.announcer.notify(event)

    def on_end(self, event):
        self.announcer.notify(event)
