"""How softpond compiles its kernels: the numba options every kernel shares, defined once.

Every ``@njit`` in softpond is this one, which fixes:

- ``cache=True``: compiled code is kept beside the source, so a process after the first loads
  it instead of compiling (docs/performance.md, "Cold compile");
- no ``fastmath``, ever: LLVM may then neither reorder nor contract ``a * b + c`` into a fused
  multiply-add, so every operation rounds where the source says and the bits are the same on
  every CPU;
- a cache entry keyed to every source the kernel can see (``_SourcesCache``): numba keys an
  entry to the kernel's own file only, so a kernel whose callee or constant lives in another
  module (the water kernel calls the sampler, ``shading.kernel_common``, ``detmath``) would
  load code compiled from that module's old text after it changed: after an edit in a
  checkout, or an upgrade in place whose ``__pycache__`` kept the old entries. Here the stamp
  also covers the module files the kernel's module imports, transitively (``sources``);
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

import ast
import hashlib
import os
import re
import time
from contextlib import contextmanager
from functools import lru_cache

from numba import njit as _njit
from numba import prange
from numba.core import event as _event
from numba.core.caching import FunctionCache, IndexDataCacheFile

__all__ = ["njit", "prange", "OPTIONS", "readonly"]

OPTIONS = {"cache": True, "error_model": "numpy"}


def njit(func=None, **options):
    """``numba.njit`` with softpond's options (``OPTIONS``); usable as ``@njit`` or ``@njit(...)``."""
    if "fastmath" in options:
        raise ValueError("softpond kernels never use fastmath: it lets LLVM change the bits")
    opts = {**OPTIONS, **options}
    cache = opts.pop("cache")  # numba's own cache is replaced by a _SourcesCache

    def make(f):
        d = _njit(**opts)(f)
        return _keyed_to_sources(d) if cache else d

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


# -- the cache keyed to every source a kernel sees ------------------------------------------------


def _package_root(path: str) -> str:
    """The folder of the top-level package that holds the module file ``path``."""
    folder = os.path.dirname(os.path.abspath(path))
    while os.path.isfile(os.path.join(os.path.dirname(folder), "__init__.py")):
        folder = os.path.dirname(folder)
    return folder


def _module_file(folder: str) -> str | None:
    """``folder.py`` or ``folder/__init__.py``, whichever exists."""
    for f in (folder + ".py", os.path.join(folder, "__init__.py")):
        if os.path.isfile(f):
            return f
    return None


# An import statement anywhere in a module, at any indent (a parenthesized list whole): those
# inside functions too, which over-covers (a kernel cannot see them) but never misses one.
_IMPORT = re.compile(r"^[ \t]*(from[ \t]+[\w.]+[ \t]+import[ \t]*(?:\([^)]*\)|[^\n]*)|import[ \t]+[^\n]*)", re.M)


@lru_cache(maxsize=None)
def _imported_files(path: str, root: str) -> tuple[str, ...]:
    """The module files of ``root``'s package that the module file ``path`` imports at module
    level (``from .x import y``, ``from ..x import y``, ``import pkg.x``), and any further in
    (``_IMPORT``): the modules whose names a kernel of ``path`` can read as globals (compiled
    in as constants or calls)."""
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError):  # not a readable file (a zip import): numba's own stamp only
        return ()
    pkg_name = os.path.basename(root)
    here = os.path.dirname(os.path.abspath(path))
    found = []
    for m in _IMPORT.finditer(text):
        try:
            node = ast.parse(m.group(1)).body[0]
        except SyntaxError:  # a docstring's line that reads like an import; a backslash continuation
            continue
        targets = []  # (folder of the module, names imported from it)
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = here
                for _ in range(node.level - 1):
                    base = os.path.dirname(base)
            elif node.module and node.module.split(".")[0] == pkg_name:
                base = os.path.dirname(root)
            else:
                continue
            folder = os.path.join(base, *node.module.split(".")) if node.module else base
            targets.append((folder, [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == pkg_name:
                    targets.append((os.path.join(os.path.dirname(root), *a.name.split(".")), []))
        for folder, names in targets:
            subs = [f for f in (_module_file(os.path.join(folder, n)) for n in names) if f]  # `from . import water`
            found += subs
            if len(subs) < len(names) or not names:  # some names are the module's own: the module too
                mod = _module_file(folder)
                if mod:
                    found.append(mod)
    return tuple(sorted({os.path.abspath(f) for f in found if os.path.abspath(f).startswith(root + os.sep)}))


def sources(path: str) -> list[str]:
    """The module file ``path`` and every module file of its package it imports, transitively
    (``_imported_files``): what a kernel defined in ``path`` can see. Sorted."""
    root = _package_root(path)
    seen, todo = set(), [os.path.abspath(path)]
    while todo:
        f = todo.pop()
        if f not in seen:
            seen.add(f)
            todo += _imported_files(f, root)
    return sorted(seen)


@lru_cache(maxsize=None)
def _file_digest(path: str, mtime_ns: int, size: int) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def sources_stamp(path: str) -> str:
    """One digest of the contents of ``sources(path)`` (each file read once per process). A
    file that cannot be read (softpond imported from a zip archive) adds its name only: there
    the stamp is numba's own, which covers the archive's copy of the kernel's module."""
    h = hashlib.sha256()
    root = _package_root(path)
    for f in sources(path):
        try:
            st = os.stat(f)
            digest = _file_digest(f, st.st_mtime_ns, st.st_size)
        except OSError:
            digest = "unreadable"
        h.update(os.path.relpath(f, root).encode() + b"\0" + digest.encode())
    return h.hexdigest()


class _SourcesCache(FunctionCache):
    """numba's cache of compiled kernels, its entries stamped with ``sources_stamp`` of the
    kernel's module besides numba's own stamp (the module's text): an entry made before any
    module the kernel imports changed is stale and compiled again. The stamp is taken when the
    cache is first used (the kernel's first call), not at import: a process reads the sources
    of the kernels it calls only (``python -X importtime``: importing softpond costs what it
    did before)."""

    def __init__(self, py_func):
        self._stamped = None
        super().__init__(py_func)

    @property
    def _cache_file(self):
        if self._stamped is None:
            stamp = (self._impl.locator.get_source_stamp(), sources_stamp(self._py_func.__code__.co_filename))
            self._stamped = IndexDataCacheFile(cache_path=self._cache_path, filename_base=self._impl.filename_base,
                                               source_stamp=stamp)
        return self._stamped

    @_cache_file.setter
    def _cache_file(self, numbas_own):  # FunctionCache.__init__ sets its own: replaced above
        pass


def _keyed_to_sources(dispatcher):
    """``dispatcher``, compiled without numba's cache, given a ``_SourcesCache``; under
    ``NUMBA_DISABLE_JIT=1`` (kernels run as Python, to step through them) the plain function."""
    if not hasattr(dispatcher, "py_func"):
        return dispatcher
    dispatcher._cache = _SourcesCache(dispatcher.py_func)
    return dispatcher


# -- saying that kernels compile (the command line turns it on) ----------------------------------

NOTICE = ("softpond: compiling softpond's kernels for this CPU, first run only: this takes up to a "
          "minute or two, once; numba caches them for later runs (`softpond warmup` compiles every "
          "kernel ahead, on all cores; docs/performance.md, "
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
