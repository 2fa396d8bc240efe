"""Where softpond's compiled kernels are kept, when an entry is trusted, and the shipped kernels.

numba's own cache (``cache=True``) falls short of what softpond needs in four ways, and this
module is the cache every softpond kernel uses instead (``jit.njit`` installs it):

1. **Keyed to one file.** numba stamps an entry with the text of the kernel's own file, so a
   kernel whose callee or constant lives in another module (the water kernel calls the sampler,
   ``shading.kernel_common``, ``detmath``) loaded code compiled from that module's old text after
   it changed. Here the stamp is a digest of the contents of every module file the kernel's
   module imports, transitively (``sources_stamp``); it holds no path and no file time, so an
   entry made at another install path from the same sources is the same entry.
2. **Entries trusted as they lie.** numba unpickles whatever file its index names: a truncated,
   garbage or swapped ``.nbc`` ended in a traceback, or loaded another kernel's code (copying
   ``_cos_k``'s entry over ``_sin_k``'s changed every stage without a word). Here the index
   records each entry's SHA-256 and the data file is checked against it before it is read;
   anything that fails to load is a miss, and the kernel is compiled again.
3. **The cache as a point of failure.** With no writable folder numba refused at import; a full
   disk failed the render. The cache is an optimisation: a folder that cannot be written, a
   failed read or write, is said once (``notice``) and the kernel compiles in this process.
4. **Every new CPU, path or environment compiles again.** numba keys an entry to the host CPU
   (its name and every feature, ``codegen.magic_tuple()``) and finds it under the install path.
   A release wheel therefore carries its kernels compiled once for a baseline CPU
   (``BASELINE``: x86-64-v3, AVX2), in ``softpond/_kernels`` with a ``MANIFEST.json``
   (``softpond.tools.shipkernels`` builds it). They are loaded where this process's CPU has
   every baseline feature and numba, llvmlite, Python and the platform are the build's; the
   code is the same operations in the same order (no fastmath, so no fused multiply-add), so
   the pixels are the same bits as a native compile's (the golden check runs on both paths).
   They are not used when numba was told a CPU (``NUMBA_CPU_NAME``: that choice is kept) or
   ``SOFTPOND_KERNELS=native``.

Lookup order for a kernel and signature: the user's cache (numba's folder rules:
``NUMBA_CACHE_DIR``, else ``__pycache__`` beside the module, else the user-wide cache folder),
keyed to this CPU; then the shipped kernels, keyed to the baseline; else compile, and keep the
result in the user's cache.
"""

from __future__ import annotations

import ast
import hashlib
import json
import logging
import os
import pickle
import platform
import re
import sys
import threading
import uuid
from functools import lru_cache

import numba
from numba.core import compiler, config
from numba.core.caching import CacheImpl, _Cache
from numba.core.runtime import rtsys
from numba.core.serialize import dumps

FORMAT = "softpond-kernel-cache-2"  # the layout of an index; another value is another cache
SHIPPED_DIR = "_kernels"  # the shipped kernels' folder inside the package
MANIFEST = "MANIFEST.json"
BUILD_ENV = "SOFTPOND_BUILD_KERNELS"  # =DIR: this process writes its kernels into DIR (the build of a wheel)
CHOICE_ENV = "SOFTPOND_KERNELS"  # =native: never load the shipped kernels
# The baseline the shipped kernels are compiled for: x86-64-v3 (every x86-64 CPU since about
# 2015 with AVX2), the features named so that the entries' key says exactly what they need.
BASELINE = {"x86_64": ("x86-64-v3", "+avx,+avx2,+bmi,+bmi2,+cx16,+f16c,+fma,+lzcnt,+movbe,+popcnt,"
                                    "+sahf,+sse3,+sse4.1,+sse4.2,+ssse3,+xsave")}

log = logging.getLogger("softpond")
_said: set[str] = set()
_lock = threading.Lock()


def notice(line: str) -> None:
    """Say ``line`` once per process (softpond's logger: one line on stderr where logging is not
    configured)."""
    with _lock:
        if line in _said:
            return
        _said.add(line)
    log.warning("softpond: %s", line)


# -- the stamp: every source a kernel sees ---------------------------------------------------------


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
    """The module files of ``root``'s package that the module file ``path`` imports
    (``from .x import y``, ``from ..x import y``, ``import pkg.x``; ``_IMPORT``): the modules
    whose names a kernel of ``path`` can read as globals (compiled in as constants or calls)."""
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError):  # not a readable file (a zip import): its name only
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
    """One digest of the contents of ``sources(path)``, each named by its path inside the
    package (so the same sources at another install path give the same stamp). A file that
    cannot be read adds its name only."""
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


# -- one folder of entries, each checked against its index ----------------------------------------


class Store:
    """The entries of one kernel in one folder: ``BASE.nbi``, the index (``FORMAT``, numba's
    version, the sources stamp, and per key the data file's name and SHA-256), and
    ``BASE.N.nbc``, the entries. ``load`` returns ``None`` for anything it cannot trust or read
    (no index, another format, version or stamp, no such key, a data file whose digest is not
    the index's, a file that does not unpickle); ``save`` writes each file through a temporary
    in the same folder and a rename, so a reader sees a whole old or a whole new file."""

    def __init__(self, folder: str, base: str, stamp: str):
        self.folder, self.base, self.stamp = folder, base, stamp
        self.index_path = os.path.join(folder, base + ".nbi")

    def _index(self) -> dict:
        try:
            with open(self.index_path, "rb") as f:
                fmt, version, stamp, overloads = pickle.loads(f.read())
        except FileNotFoundError:
            return {}
        except Exception:  # garbage, truncated, another format: an empty index  # noqa: BLE001
            return {}
        if (fmt, version, stamp) != (FORMAT, numba.__version__, self.stamp) or not isinstance(overloads, dict):
            return {}
        return overloads

    def load(self, key):
        entry = self._index().get(key)
        if not (isinstance(entry, tuple) and len(entry) == 2):
            return None
        name, digest = entry
        try:
            with open(os.path.join(self.folder, os.path.basename(str(name))), "rb") as f:
                data = f.read()
        except OSError:
            return None
        if hashlib.sha256(data).hexdigest() != digest:
            notice(f"a kernel cache entry does not match its index ({os.path.join(self.folder, name)}): "
                   "compiling it again")
            return None
        return pickle.loads(data)

    def save(self, key, payload) -> None:
        data = dumps(payload)
        overloads = self._index()
        names = {n for n, _ in overloads.values()}
        name = overloads.get(key, (None, None))[0]
        if name is None:
            name = next(f"{self.base}.{i}.nbc" for i in range(1, len(names) + 2) if f"{self.base}.{i}.nbc" not in names)
        os.makedirs(self.folder, exist_ok=True)
        _write(os.path.join(self.folder, name), data)
        overloads[key] = (name, hashlib.sha256(data).hexdigest())
        _write(self.index_path, pickle.dumps((FORMAT, numba.__version__, self.stamp, overloads), protocol=-1))


def _write(path: str, data: bytes) -> None:
    tmp = f"{path}.tmp.{uuid.uuid4().hex[:12]}"
    try:
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


# -- the shipped kernels ---------------------------------------------------------------------------


def shipped_folder() -> str:
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), SHIPPED_DIR)


def _host_features() -> set[str]:
    import llvmlite.binding as ll

    return {f for f, on in ll.get_host_cpu_features().items() if on}


def build_identity() -> dict:
    """What a shipped kernel depends on besides its sources: the manifest's fields, as this
    process has them."""
    import llvmlite

    return {"format": FORMAT, "python": "%d.%d%s" % (*sys.version_info[:2], getattr(sys, "abiflags", "")),
            "implementation": sys.implementation.name, "numba": numba.__version__,
            "llvmlite": llvmlite.__version__, "system": platform.system(), "machine": platform.machine()}


@lru_cache(maxsize=1)
def shipped() -> tuple[str, tuple] | None:
    """``(folder, magic tuple)`` of the shipped kernels where this process can use them, else
    ``None`` (why is said, once, where there are shipped kernels that do not fit)."""
    folder = shipped_folder()
    if os.environ.get(BUILD_ENV) or os.environ.get(CHOICE_ENV, "").strip().lower() == "native":
        return None
    try:
        with open(os.path.join(folder, MANIFEST), encoding="utf-8") as f:
            manifest = json.load(f)
    except FileNotFoundError:
        return None  # a source install: nothing shipped
    except (OSError, ValueError) as e:
        notice(f"the shipped kernels' manifest cannot be read ({e}): compiling for this CPU")
        return None
    here = build_identity()
    for k, v in here.items():
        if manifest.get(k) != v:
            notice(f"the shipped kernels are for {k} {manifest.get(k)} and this is {v}: compiling for this CPU")
            return None
    if config.CPU_NAME is not None:  # the user chose a CPU for numba: theirs is compiled
        return None
    missing = sorted({f.lstrip("+") for f in manifest["cpu_features"].split(",")} - _host_features())
    if missing:
        notice(f"this CPU lacks {', '.join(missing)}, which the shipped kernels ({manifest['cpu_name']}) use: "
               "compiling for this CPU")
        return None
    return folder, tuple(manifest["magic_tuple"])


# -- the cache numba's dispatcher calls --------------------------------------------------------------


class KernelCache(_Cache):
    """The cache of one kernel (``py_func``), in numba's cache interface (``load_overload``,
    ``save_overload``): the user's store keyed to this CPU, then the shipped kernels keyed to
    the baseline (module docstring). The stores are found at the first call, not at import."""

    def __init__(self, py_func):
        self._py_func = py_func
        self._enabled = True
        self._stores = None  # (user Store or None, shipped Store or None, shipped magic tuple)
        code = py_func.__code__
        qualname = getattr(py_func, "__qualname__", py_func.__name__)
        modname = os.path.splitext(os.path.basename(code.co_filename))[0]
        # numba's own file naming: module.qualname-firstline.pyXY
        self._base = "%s.%s-%d.py%d%d%s" % (modname, qualname.replace("<", "").replace(">", ""), code.co_firstlineno,
                                              *sys.version_info[:2], getattr(sys, "abiflags", ""))
        h = lambda b: hashlib.sha256(b).hexdigest()  # noqa: E731
        closure = b"" if py_func.__closure__ is None else dumps(tuple(c.cell_contents for c in py_func.__closure__))
        self._code_key = (h(code.co_code), h(closure))

    def __repr__(self):
        return f"<KernelCache {self._base}>"

    @property
    def cache_path(self):
        user = self._open()[0]
        return user.folder if user else None

    def enable(self):
        self._enabled = True

    def disable(self):
        self._enabled = False

    def flush(self):
        user = self._open()[0]
        if user:
            try:
                os.unlink(user.index_path)
            except OSError:
                pass

    def _open(self):
        if self._stores is None:
            path = self._py_func.__code__.co_filename
            stamp = sources_stamp(path)
            rel = os.path.relpath(os.path.dirname(os.path.abspath(path)), os.path.dirname(_package_root(path)))
            build = os.environ.get(BUILD_ENV)
            if build:
                user = Store(os.path.join(build, rel), self._base, stamp)
            else:
                folder = _user_folder(self._py_func, path)
                user = Store(folder, self._base, stamp) if folder else None
            ship = shipped()
            shipped_store = Store(os.path.join(ship[0], rel), self._base, stamp) if ship else None
            self._stores = (user, shipped_store, ship[1] if ship else None)
        return self._stores

    def load_overload(self, sig, target_context):
        if not self._enabled:
            return None
        # numba refreshes the whole target context here, which imports every implementation
        # registry it has (and SciPy's BLAS where SciPy is installed): half a second of a warm
        # process, needed only to compile (numba's compiler refreshes it itself). Loading code
        # needs the runtime (NRT) whose functions the code calls.
        rtsys.initialize(target_context)
        user, ship, ship_magic = self._open()
        tries = []
        if user:
            tries.append((user, target_context.codegen().magic_tuple()))
        if ship:
            tries.append((ship, ship_magic))
        for store, magic in tries:
            try:
                payload = store.load((sig, magic, self._code_key))
                if payload is not None:
                    return compiler.CompileResult._rebuild(target_context, *payload)
            except Exception as e:  # an entry that does not load: compile it again  # noqa: BLE001
                notice(f"a kernel cache entry in {store.folder} could not be loaded ({type(e).__name__}): "
                       "compiling it again")
        return None

    def save_overload(self, sig, cres):
        user = self._open()[0]
        if not (self._enabled and user and _cachable(cres)):
            return
        try:
            user.save((sig, cres.codegen.magic_tuple(), self._code_key), cres._reduce())
        except OSError as e:
            notice(f"cannot write the kernel cache in {user.folder} ({e.strerror or e}): later processes "
                   "compile again (set NUMBA_CACHE_DIR to a writable folder)")


def _cachable(cres) -> bool:
    return all(x.can_cache for x in cres.lifted) and not cres.library.has_dynamic_globals


def _user_folder(py_func, path: str) -> str | None:
    """The first folder numba's own rules give (``NUMBA_CACHE_DIR``, else ``__pycache__``
    beside the module, else the user-wide cache folder) that can be written, else ``None``
    (said once: kernels then compile in every process)."""
    for cls in CacheImpl._locator_classes:
        try:
            locator = cls.from_function(py_func, path)
        except Exception:  # noqa: BLE001  # a locator that cannot tell: the next one
            locator = None
        if locator is not None:
            return locator.get_cache_path()
    notice("no writable folder for the kernel cache (NUMBA_CACHE_DIR, __pycache__, the user cache folder): "
           "kernels compile in every process; set NUMBA_CACHE_DIR to a writable folder")
    return None


def install(dispatcher):
    """``dispatcher`` with a ``KernelCache``; under ``NUMBA_DISABLE_JIT=1`` (kernels run as Python,
    to step through them) the plain function as it is."""
    if not hasattr(dispatcher, "py_func"):
        return dispatcher
    dispatcher._cache = KernelCache(dispatcher.py_func)
    return dispatcher
